"""The ``scale`` section of ``minwarp bench`` (issue 10): the replay where users work.

Per case (example shot, resolution, p), in a child process of its own (so that its peak memory
is its own): build the root LDI, flow model and plan (:func:`tools.bake.build_flow`,
:func:`planner.plan.make_plan` with ``raise_p``), warm the kernels, then in that process:

- ``floor_ms_per_mp``: the memory floor, best of :data:`FLOOR_REPEATS` single-thread NumPy
  copies of :data:`FLOOR_BYTES_PER_PIXEL` bytes per frame pixel (96 MB per megapixel read and
  written once), in ms per megapixel;
- ``ms_per_mp_sample``: the CPU executor's wall time per sample (all numba threads) over the
  frame's megapixels, on the first ``steps`` samples of the traversal (a valid progressive
  prefix; the whole plan when it is shorter), and ``ratio`` = that over the floor. The time of
  a one-sample replay (``replay_fixed_ms``: layer sorting, buffers, the root sample) is taken
  apart; a plan of one sample reports it as its per-sample time;
- ``optimum_ms_per_mp_sample`` and ``warp_over_optimum``: the theoretical-optimum pass
  (:mod:`gpu.competitors.optimum`) on the same prefix;
- ``peak_rss_mib`` after the build and after the replays (``resource.getrusage``: the child's
  peak), ``peak_mib_per_mp`` and the executor's own state (``state_mib``);
- ``stage_peak_mib``: the peak RSS inside each stage (load, LDI render, flow fit, plan, replay,
  optimum) from :class:`RssSampler`, and the bytes the flow model (``flow_model_mib``: half
  offsets by default) and the LDI (``ldi_mib``) hold.

``python -m tools.bench.scale --render SHOT WxH P [--tile T]`` runs one user's ``minwarp render`` (bake,
then replay of the plan file, albedo, CPU executor, the default sample budget) with seconds
and peak RSS per stage: the 4096 x 2160 garden figure of the notes.

Compile time: a child imports the kernels and replays the warm-up case with a fresh
``NUMBA_CACHE_DIR`` (cold: numba compiles and writes the cache), then a second child with the
same folder (warm: loads it).

The full bench runs :func:`full_cases` (every example shot at 512 x 512 with p = 1 and at
1024 x 1024 with p = 2, and garden at 2048 x 1080 with p = 2); ``--quick`` runs none unless
``MINWARP_BENCH_SCALE=1`` (then :func:`quick_cases`). Run the section alone with
``python -m tools.bench.scale [--quick] [--out DIR] [--cases garden:512x512:1,...]``.

Before / after in one run: ``--against DIR`` (another checkout of minwarp, e.g. ``git worktree
add /tmp/base main``) runs every case a second time, right after, with that checkout's code (a
child started in DIR), and the tables list both rows and the per-stage times (request, search,
shade, aggregate, ms per sample) side by side with the speed-up. The children get the caller's
environment except ``OMP_WAIT_POLICY`` when only :mod:`gpu.cpu` set it (each checkout keeps its
own default).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

FLOOR_BYTES_PER_PIXEL = 96
FLOOR_REPEATS = 5
#: samples replayed per case (a prefix of the traversal)
DEFAULT_STEPS = 48
#: seconds a case may take in its child process
CASE_TIMEOUT_S = 1800
REPO = Path(__file__).resolve().parents[2]
#: the user's OMP_WAIT_POLICY (importing gpu.cpu sets a default in this process's environment)
_USER_OMP_WAIT_POLICY = os.environ.get("OMP_WAIT_POLICY")
#: per-sample stages of the CPU executor's stats, in pass order
STAGES = ("request", "search", "shade", "aggregate")


@dataclass(frozen=True)
class ScaleCase:
    shot: str
    width: int
    height: int
    p: float = 1.0
    steps: int = DEFAULT_STEPS

    @property
    def label(self) -> str:
        return f"{self.shot} {self.width}x{self.height} p={self.p:g}"


def full_cases() -> list[ScaleCase]:
    import examples

    shots = sorted(examples.SHOTS)
    return ([ScaleCase(s, 512, 512, 1.0) for s in shots] + [ScaleCase(s, 1024, 1024, 2.0) for s in shots]
            + [ScaleCase("garden", 2048, 1080, 2.0)])


def quick_cases() -> list[ScaleCase]:
    return [ScaleCase("garden", 512, 512, 1.0, steps=24)]


def parse_cases(text: str) -> list[ScaleCase]:
    """``SHOT:WxH:P[:STEPS],...`` (``--cases``) as cases; ValueError names the bad item."""
    cases = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        parts = item.split(":")
        try:
            if len(parts) not in (3, 4):
                raise ValueError
            w, h = (int(v) for v in parts[1].lower().split("x"))
            case = ScaleCase(parts[0], w, h, float(parts[2]), int(parts[3]) if len(parts) == 4 else DEFAULT_STEPS)
            if w <= 0 or h <= 0 or case.p <= 0 or case.steps <= 0:
                raise ValueError
        except ValueError:
            raise ValueError(f"--cases: {item!r} is not SHOT:WxH:P[:STEPS] with positive sizes, p and steps") from None
        cases.append(case)
    if not cases:
        raise ValueError("--cases: no case given")
    return cases


def enabled(quick: bool) -> bool:
    """The section runs in the full bench, and in ``--quick`` only with MINWARP_BENCH_SCALE=1."""
    flag = os.environ.get("MINWARP_BENCH_SCALE")
    if flag is not None:
        return flag not in ("", "0", "no", "false")
    return not quick


def floor_ms_per_mp(n_px: int) -> float:
    """Best of FLOOR_REPEATS single-thread copies of FLOOR_BYTES_PER_PIXEL bytes per pixel, ms per MP."""
    import numpy as np

    src = np.ones(n_px * FLOOR_BYTES_PER_PIXEL // 8, np.float64)
    dst = np.empty_like(src)
    best = float("inf")
    for _ in range(FLOOR_REPEATS):
        t = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t)
    return 1e3 * best / (n_px / 1e6)


def _peak_rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


class RssSampler:
    """Resident set size of this process over time: a daemon thread reads ``/proc/self/statm``
    every ``interval`` seconds (and :meth:`sample` reads it at once). :meth:`peaks` gives the
    largest RSS (MiB) inside consecutive stage windows given by their durations (the ``seconds``
    dicts of :func:`tools.bake.bake` / :func:`tools.bake.replay`); a stage shorter than the
    interval gets the samples around it. Linux only (``statm`` field 2, pages)."""

    def __init__(self, interval: float = 0.005):
        import threading

        self.interval = interval
        self.page = os.sysconf("SC_PAGE_SIZE")
        self.times: list[float] = []
        self.rss: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def sample(self) -> None:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        self.times.append(time.perf_counter())
        self.rss.append(pages * self.page / 2**20)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.interval)

    def __enter__(self) -> "RssSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()

    def peak(self, t0: float, t1: float) -> float:
        """Largest RSS (MiB) sampled in [t0, t1], widened to the nearest sample on each side."""
        import bisect

        i = max(0, bisect.bisect_left(self.times, t0) - 1)
        j = min(len(self.times), bisect.bisect_right(self.times, t1) + 1)
        return max(self.rss[i:j], default=float("nan"))

    def peaks(self, start: float, seconds: dict[str, float]) -> dict[str, float]:
        """{stage: peak MiB} for stages run back to back from ``start`` for ``seconds[stage]`` each."""
        out, t = {}, start
        for name, dt in seconds.items():
            out[name] = self.peak(t, t + dt)
            t += dt
        return out


def run_case(case: ScaleCase, out: Path) -> dict:
    """One case in this process (the child's side; see the module docstring)."""
    import usd_plugin  # noqa: F401  (registers the schema before the shot is authored)
    import examples
    import numba

    from gpu.competitors.warmup import warmup_forward as warm_forward
    from gpu.competitors.optimum import OptimumPass
    from gpu.cpu import CpuExecutor, warmup
    from planner.plan import make_plan
    from tools.bake import BakeSettings, build_flow

    t0 = time.perf_counter()
    warmup()
    warm_forward()
    warm_s = time.perf_counter() - t0
    path = examples.SHOTS[case.shot].author(out / "scenes" / f"{case.shot}.usda")
    settings = BakeSettings(res=(case.width, case.height), p=case.p, shading="albedo")
    with RssSampler() as rss:
        t = time.perf_counter()
        _, effects, _, ldi, model, build_seconds = build_flow(path, settings, log=lambda m: None)
        t_plan = time.perf_counter()
        plan = make_plan(model, p=case.p, tile=settings.tile, seed=0, raise_p=True, warn=lambda m: None)
        t_replay = time.perf_counter()
        build_s = t_replay - t
        rss_build = _peak_rss_mib()
        n_px = case.width * case.height
        mp = n_px / 1e6
        floor = floor_ms_per_mp(n_px)
        frac = min(1.0, case.steps / plan.n_samples)
        stats: dict = {}
        t_warp = time.perf_counter()
        fixed_ms, warp_ms = _per_sample_ms(CpuExecutor(premultiplied=True), ldi, model, plan, frac, stats)
        t_opt = time.perf_counter()
        _, opt_ms = _per_sample_ms(OptimumPass(premultiplied=True), ldi, model, plan, frac, {})
        t_end = time.perf_counter()
    stages = rss.peaks(t, _stage_seconds(build_seconds))
    stages.update(plan=rss.peak(t_plan, t_replay), replay=rss.peak(t_warp, t_opt), optimum=rss.peak(t_opt, t_end))
    row = {**asdict(case), "effects": ",".join(effects.names), "n_samples": plan.n_samples, "plan_p": float(plan.p),
           "steps_replayed": stats["steps"], "threads": numba.get_num_threads(), "build_s": build_s,
           "kernel_load_s": warm_s, "floor_ms_per_mp": floor, "replay_fixed_ms": fixed_ms, "ms_per_sample": warp_ms,
           "ms_per_mp_sample": warp_ms / mp, "ratio": warp_ms / mp / floor, "optimum_ms_per_mp_sample": opt_ms / mp,
           "warp_over_optimum": warp_ms / opt_ms, "tiles_searched": stats["tile_searched_fraction"],
           "requested": stats["requested_fraction"],
           "passes_ms": {k: stats[f"{k}_ms_per_sample"] for k in ("request", "search", "shade", "aggregate")},
           "state_mib": stats["state_bytes"] / 2**20, "peak_rss_build_mib": rss_build,
           "peak_rss_mib": _peak_rss_mib(), "stage_peak_mib": stages,
           "flow_model_mib": model_bytes(model) / 2**20, "ldi_mib": ldi_bytes(ldi) / 2**20}
    row["peak_mib_per_mp"] = row["peak_rss_mib"] / mp
    return row


def _stage_seconds(build_seconds: dict[str, float]) -> dict[str, float]:
    """:func:`tools.bake.build_flow`'s stages as the section names them: load (with the guard-band
    probe), ldi (render and shading), flow (pilots and fit)."""
    b = build_seconds
    return {"load": b.get("load", 0.0) + b.get("guard", 0.0), "ldi": b.get("shading", 0.0), "flow": b.get("flow", 0.0)}


def model_bytes(model) -> int:
    """Bytes of a flow model's per-pixel arrays in memory (root, pilot offsets, valid flags)."""
    return int(model.root.nbytes + model.weights.nbytes + model.valid.nbytes)


def ldi_bytes(ldi) -> int:
    """Bytes an LDI's per-pixel arrays hold in memory (a channel not loaded holds none)."""
    names = ("color", "depth", "position", "normal", "albedo", "object_id", "prim_id", "bary", "irradiance",
             "visibility")
    return int(sum(getattr(ldi, k).nbytes for k in names if getattr(ldi, k).strides.count(0) == 0))


def render_case(shot: str, width: int, height: int, p: float, out: Path, tile: int = 16) -> dict:
    """A user's ``minwarp render`` of ``shot`` (albedo, CPU executor, default sample budget) in
    this process: :func:`tools.bake.bake` then :func:`tools.bake.replay` of the plan file, with
    seconds and peak RSS (MiB, :class:`RssSampler`) per stage, the sample count and the image's
    SSIM / PSNR against nothing (a 4K reference does not fit this machine's time)."""
    import usd_plugin  # noqa: F401
    import examples

    from gpu.cpu import warmup
    from tools.bake import BakeSettings, bake, replay

    warmup()
    path = examples.SHOTS[shot].author(out / "scenes" / f"{shot}.usda")
    plan_path = out / f"{shot}-{width}x{height}.plan.usdc"
    settings = BakeSettings(res=(width, height), p=p, shading="albedo", tile=tile)
    with RssSampler() as rss:
        t = time.perf_counter()
        bake_seconds = bake(path, plan_path, settings, log=lambda m: print(m, file=sys.stderr, flush=True))
        t_replay = time.perf_counter()
        replay_seconds, stats, files = replay(plan_path, out / f"{shot}-{width}x{height}.exr", "cpu",
                                              log=lambda m: print(m, file=sys.stderr, flush=True))
    bake_stages = {"load": bake_seconds["load"] + bake_seconds["guard"], "ldi": bake_seconds["shading"],
                   "flow": bake_seconds["flow"], "plan": bake_seconds["planning"], "plan_write": bake_seconds["write"]}
    peaks = rss.peaks(t, bake_stages)
    peaks.update({f"replay_{k}": v for k, v in rss.peaks(t_replay, replay_seconds).items()})
    return {"shot": shot, "width": width, "height": height, "p": p, "tile": tile, "n_samples": stats.get("n_samples"),
            "steps": stats.get("steps"), "seconds": {**bake_stages, **{f"replay_{k}": v for k, v in replay_seconds.items()}},
            "stage_peak_mib": peaks, "peak_rss_mib": _peak_rss_mib(), "files": [str(f) for f in files]}


def _per_sample_ms(executor, ldi, model, plan, frac: float, stats: dict) -> tuple[float, float]:
    """(fixed ms of a replay, ms per further sample): a replay of the root sample alone, then of
    the prefix ``frac``; the per-sample cost is the difference over the extra samples (the
    one-sample replay's time when the plan has one sample). ``stats`` gets the prefix's."""
    t = time.perf_counter()
    executor.replay(ldi, model, plan, progressive=1.0 / plan.n_samples)
    fixed = 1e3 * (time.perf_counter() - t)
    t = time.perf_counter()
    executor.replay(ldi, model, plan, progressive=frac, stats=stats)
    total = 1e3 * (time.perf_counter() - t)
    n = stats["steps"]
    if n > 1 and total > fixed:
        return fixed, (total - fixed) / (n - 1)
    return fixed, total / n  # one sample, or timing noise larger than the samples' cost


def child_env(extra: dict | None = None) -> dict:
    """The environment of a case's child: this one's, less an OMP_WAIT_POLICY the user did not set."""
    env = {**os.environ, **(extra or {})}
    if _USER_OMP_WAIT_POLICY is None and "OMP_WAIT_POLICY" not in (extra or {}):
        env.pop("OMP_WAIT_POLICY", None)
    return env


def _child(args: list[str], env: dict | None = None, timeout: float = CASE_TIMEOUT_S, repo: Path = REPO) -> dict:
    done = subprocess.run([sys.executable, "-m", "tools.bench.scale", *args], cwd=repo, capture_output=True,
                          text=True, timeout=timeout, env=child_env(env))
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        return {"error": f"exit {done.returncode}: {tail[0]}"}
    return json.loads(lines[-1])


def compile_times() -> dict:
    """Cold (fresh NUMBA_CACHE_DIR) and warm (the same folder again) kernel start-up, each in a
    child process: seconds to import the kernels and to run the warm-up replays."""
    with tempfile.TemporaryDirectory(prefix="minwarp-numba-") as cache:
        cold = _child(["--compile"], env={"NUMBA_CACHE_DIR": cache}, timeout=600)
        warm = _child(["--compile"], env={"NUMBA_CACHE_DIR": cache}, timeout=600)
    return {"cold": cold, "warm": warm}


def _compile_probe() -> dict:
    t = time.perf_counter()
    from gpu.competitors.warmup import warmup_forward as warm_forward
    from gpu.cpu import warmup

    t_import = time.perf_counter() - t
    t = time.perf_counter()
    warmup()
    warm_forward()
    return {"import_s": t_import, "compile_or_load_s": time.perf_counter() - t}


def run(quick: bool, out: Path, log=print, cases: list[ScaleCase] | None = None, against: Path | None = None,
        compile_probe: bool = True) -> dict:
    """The section: {"compile": ..., "rows": [...]}, each case in a child; with ``against`` (a
    checkout), every case again with that code right after (rows with ``code`` "base")."""
    cases = cases if cases is not None else (quick_cases() if quick else full_cases())
    t0 = time.perf_counter()
    result = {"compile": compile_times() if compile_probe else {"measured": False, "cold": {}, "warm": {}},
              "rows": []}
    if against is not None:
        result["against"] = str(against)
    c = result["compile"]
    if compile_probe:
        log(f"bench: scale: numba cold {c['cold'].get('compile_or_load_s', float('nan')):.1f} s, warm "
            f"{c['warm'].get('compile_or_load_s', float('nan')):.2f} s")
    for case in cases:
        args = ["--case", case.shot, f"{case.width}x{case.height}", str(case.p), str(case.steps), "--out", str(out)]
        runs = [("new", REPO)] + ([("base", Path(against))] if against is not None else [])
        for code, repo in runs:
            row = _child(args, repo=repo)
            row["label"] = case.label if code == "new" or against is None else f"{case.label} (base)"
            if against is not None:
                row["code"] = code
            result["rows"].append(row)
            if "error" in row:
                log(f"bench: scale: {row['label']}: {row['error']}")
            else:
                log(f"bench: scale: {row['label']}: n_s {row['n_samples']}, {row['ms_per_mp_sample']:.1f} ms/MP-sample "
                    f"(floor {row['floor_ms_per_mp']:.1f}, x{row['ratio']:.1f}), optimum x{row['warp_over_optimum']:.2f}, "
                    f"peak {row['peak_rss_mib']:.0f} MiB ({row['peak_mib_per_mp']:.0f} MiB/MP); per sample "
                    + ", ".join(f"{k} {row['passes_ms'][k]:.1f}" for k in STAGES) + " ms")
    result["seconds"] = time.perf_counter() - t0
    return result


def stage_lines(rows: list[dict]) -> list[str]:
    """The per-stage table: ms per sample of each stage and in all; a "(base)" row is followed by
    the speed-up of the row before it (the same case with the new code) over it."""
    lines = ["| case | request | search | shade | aggregate | ms/sample | ms/MP-sample | speed-up |",
             "|---|---|---|---|---|---|---|---|"]
    prev = None
    for r in rows:
        if "error" in r or "passes_ms" not in r:
            prev = None
            continue
        pm = r["passes_ms"]
        speed = ""
        if r.get("code") == "base" and prev is not None and prev.get("ms_per_sample"):
            speed = f"x{r['ms_per_sample'] / prev['ms_per_sample']:.2f} (new over base: " + ", ".join(
                f"{k} x{pm[k] / prev['passes_ms'][k]:.2f}" for k in STAGES if prev["passes_ms"].get(k)) + ")"
        lines.append(f"| {r['label']} | " + " | ".join(f"{pm[k]:.1f}" for k in STAGES)
                     + f" | {r['ms_per_sample']:.1f} | {r['ms_per_mp_sample']:.1f} | {speed} |")
        prev = r if r.get("code") != "base" else None
    return lines


def markdown_lines(scale: dict) -> list[str]:
    """The section's tables for bench.md."""
    c = scale["compile"]
    fmt = lambda d, k: f"{d[k]:.2f}" if k in d else d.get("error", "?")  # noqa: E731
    lines = ["", "## Scale: ms per megapixel-sample against the memory floor (CPU executor, albedo)", "",
             (f"Kernels: cold start (fresh NUMBA_CACHE_DIR) {fmt(c['cold'], 'compile_or_load_s')} s, warm "
              f"{fmt(c['warm'], 'compile_or_load_s')} s (import {fmt(c['warm'], 'import_s')} s). "
              if c.get("measured", True) else "Kernels: compile time not measured (--no-compile). ")
             + "Floor: best of "
             f"{FLOOR_REPEATS} single-thread copies of {FLOOR_BYTES_PER_PIXEL} B per frame pixel in the same process. "
             "Times: wall clock, all numba threads, the first `steps` samples of the traversal.", "",
             "| case | n_s | steps | ms/MP-sample | floor ms/MP | ratio | optimum ms/MP-sample | warp/optimum | "
             "tiles searched | flow requested | peak MiB | MiB/MP | state MiB | replay fixed ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in scale["rows"]:
        if "error" in r:
            lines.append(f"| {r['label']} | {r['error']} ||||||||||||")
            continue
        lines.append(f"| {r['label']} | {r['n_samples']} | {r['steps_replayed']} | {r['ms_per_mp_sample']:.1f} | "
                     f"{r['floor_ms_per_mp']:.1f} | {r['ratio']:.1f} | {r['optimum_ms_per_mp_sample']:.1f} | "
                     f"{r['warp_over_optimum']:.2f} | {r['tiles_searched']:.2f} | {r['requested']:.2f} | "
                     f"{r['peak_rss_mib']:.0f} | {r['peak_mib_per_mp']:.0f} | {r['state_mib']:.0f} | "
                     f"{r.get('replay_fixed_ms', float('nan')):.0f} |")
    lines += ["", "Per sample and stage (ms, wall clock: request = mark + request + Jacobian, search, shade, "
              "aggregate = flushes of tile slots); with `--against`, each case's base row follows it:", ""]
    lines += stage_lines(scale["rows"])
    lines += ["", "Peak resident memory per stage (MiB; a thread samples /proc/self/statm every 5 ms; each stage's "
              "peak includes what earlier stages still hold, and the process's ~0.3-0.5 GiB of libraries), and the "
              "bytes the flow model and the LDI hold in memory:", "",
              "| case | load | LDI render | flow fit | plan | replay | optimum | flow model MiB | LDI MiB | peak MiB/MP |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in scale["rows"]:
        st = r.get("stage_peak_mib")
        if not st:
            continue
        lines.append(f"| {r['label']} | " + " | ".join(f"{st.get(k, float('nan')):.0f}" for k in
                                                      ("load", "ldi", "flow", "plan", "replay", "optimum"))
                     + f" | {r['flow_model_mib']:.0f} | {r['ldi_mib']:.0f} | {r['peak_mib_per_mp']:.0f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.scale", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="garden 512x512 only")
    ap.add_argument("--out", type=Path, default=Path("out/bench"), help="folder for scenes and scale.json / scale.md")
    ap.add_argument("--case", nargs=4, metavar=("SHOT", "WxH", "P", "STEPS"), help=argparse.SUPPRESS)
    ap.add_argument("--compile", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--render", nargs=3, metavar=("SHOT", "WxH", "P"),
                    help="one `minwarp render` (albedo, CPU) with seconds and peak RSS per stage, as JSON")
    ap.add_argument("--tile", type=int, default=16, help="tile size of --render's plan (default 16)")
    ap.add_argument("--cases", metavar="SHOT:WxH:P[:STEPS],...",
                    help=f"run these cases instead of the default set (steps default {DEFAULT_STEPS})")
    ap.add_argument("--against", type=Path, metavar="DIR",
                    help="another minwarp checkout: run every case with its code too, right after (before/after)")
    ap.add_argument("--no-compile", action="store_true", help="skip the cold / warm compile probe")
    args = ap.parse_args(argv)
    if args.compile:
        print(json.dumps(_compile_probe()))
        return 0
    if args.render:
        shot, res, p = args.render
        w, h = (int(v) for v in res.split("x"))
        print(json.dumps(render_case(shot, w, h, float(p), args.out, args.tile)))
        return 0
    if args.case:
        shot, res, p, steps = args.case
        w, h = (int(v) for v in res.split("x"))
        print(json.dumps(run_case(ScaleCase(shot, w, h, float(p), int(steps)), args.out)))
        return 0
    try:
        cases = parse_cases(args.cases) if args.cases else None
    except ValueError as e:
        ap.error(str(e))
    if args.against is not None and not (args.against / "tools" / "bench" / "scale.py").is_file():
        ap.error(f"--against: {args.against} is not a minwarp checkout (no tools/bench/scale.py)")
    import usd_plugin  # noqa: F401  (registers the schema before the children author stages)
    import examples

    unknown = sorted({c.shot for c in cases or []} - set(examples.SHOTS))
    if unknown:
        ap.error(f"--cases: unknown shot {unknown[0]!r} (one of {', '.join(sorted(examples.SHOTS))})")
    result = run(args.quick, args.out, cases=cases, against=args.against, compile_probe=not args.no_compile)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scale.json").write_text(json.dumps(result, indent=2))
    (args.out / "scale.md").write_text("\n".join(markdown_lines(result)[1:]) + "\n")
    print(f"wrote {args.out / 'scale.json'}, {args.out / 'scale.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
