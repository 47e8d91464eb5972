"""Fuzz the plan / side-car readers: mutated bytes, mutated USD values and mutated usda text.

``python -m tools.fuzz_readers --inputs N --seed S --out DIR [--jobs J] [--replay-every R]``

What is measured: for each of N mutants of one small valid plan (an example shot baked at
16x16, side-cars included), how the public readers and the command line react, one child
process per mutant (forked from a parent that imported and warmed up everything once, so a
crash inside usd-core's or OpenEXR's C++ kills only that child). The mutant is a pure
function of ``(seed, index)``: ``--only INDEX[,INDEX]`` rebuilds and reruns given ones, and
``--keep`` leaves their files under ``DIR/mutants/``.

Mutation kinds (the ``kind`` of each input):

- ``bytes:<file>`` (``usdc``, ``ldi``, ``flow``): bit flips, truncation, byte runs, random
  bytes, insertion / deletion, chunk duplication, zeroed headers, on the plan layer or one
  EXR side-car; positions are biased to the file's header (and the usdc table of contents);
- ``value``: an edit authored with ``pxr.Sdf`` on a copy of the layer: NaN / inf / huge /
  negative / zero numbers, wrong array lengths, out-of-range and negative indices, wrong
  attribute types, deleted attributes or values, broken prim types, applied schemas and
  default prim, bad strings, asset paths swapped between the side-cars or pointing at a
  side-car of another plan of the same shot (a different frame), or an LDI side-car of that
  plan copied over this one's;
- ``text``: the layer written as ``.usda`` with a token or line mutated.

Probes run on each mutant (in the child, in this order): ``minwarp info`` on the layer,
``minwarp info`` on the LDI side-car when it was mutated, for every R-th input ``minwarp replay
--backend cpu``, then ``usd_io.info``, ``usd_io.read_flow``, ``usd_io.read_plan`` and
``Ldi.read_exr`` on the LDI side-car. Each probe is classified:

- ``clean_error``: a MinwarpError (API) or exit 2 with one line ``minwarp: ...`` on stderr
  (file-descriptor level, so raw C++ lines count) (CLI);
- ``noisy_error``: exit 2 but stderr is not exactly that one line;
- ``accepted_same``: read without error and equal to what the original plan reads as
  (NaN-aware, paths of the mutant's folder ignored); for replay, the same output pixels;
- ``wrong_success``: read without error, different from the original, and either the mutation
  can never make a valid plan (value / side-car mutations) or what was read breaks an
  invariant of the data model (non-finite values, indices out of range, a stack that
  underflows, metadata disagreeing between the layer and its side-cars...);
- ``silent_change``: read without error, different, every invariant holds, from a byte or
  text mutation: only a checksum or content id would catch it (counted as a wrong success
  by the fuzz test, reported apart so the cause is clear);
- ``traceback``: any other exception (type, message, top minwarp frame, innermost frame);
- ``crash``: the child died of a signal or exited without a result (the probe running and
  the faulthandler's Python stack are recorded); ``timeout``: killed after ``--timeout`` s;
- ``contained``: a crash or timeout inside a library reader called directly, after every
  command on the same input gave its one clean line (the commands probe layers in a child
  first): the C++ crashes counted apart, which minwarp's commands turn into one line.

An input's class is its worst probe's (crash > timeout > traceback > wrong_success >
noisy_error > silent_change > contained > clean_error > accepted_same). ``DIR/summary.json`` holds the
counts per class, per mutation kind and per probe, the bad outcomes grouped by cause (one
signature per exception type + top frame + message with numbers and paths masked) with up to
20 examples per class, and the throughput; the first mutant of each bad group is kept under
``DIR/examples/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import io
import json
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CLASSES = ("crash", "timeout", "traceback", "wrong_success", "noisy_error", "silent_change", "contained",
           "clean_error", "accepted_same")
"""``contained``: usd-core's or OpenEXR's C++ crashed (or hung) in a library reader called directly,
while every ``minwarp`` command on the same input gave its one clean line (the commands read layers
in a probe child first, :func:`flowschema.usd_io.probe_layer`): the crashes counted apart."""
BAD = CLASSES[:6]
SEVERITY = {c: i for i, c in enumerate(CLASSES)}
KINDS = (("bytes:usdc", 0.15), ("bytes:ldi", 0.15), ("bytes:flow", 0.15), ("value", 0.40), ("text", 0.15))
STEM = "plan"  # base files: plan.usdc, plan.ldi.exr, plan.flow.exr, plan.timings.json, shot.usda
MAX_EXAMPLES = 20


# --- the base plans -----------------------------------------------------------------------------

@dataclasses.dataclass
class Base:
    """The valid plan every mutant starts from, what its readers return, and a sibling plan."""

    folder: Path  # plan.usdc + side-cars + shot.usda
    other: Path  # the same shot at another frame: other.usdc + side-cars
    ref: dict  # probe name -> normalised reference result
    replay_pixels: dict  # output file name -> array
    info_text: list  # normalised `minwarp info` lines of the layer
    ldi_info_text: list  # normalised `minwarp info` lines of the LDI side-car
    attrs: list  # [(prim path, attribute name, type name)] authored in the layer
    usda: str  # the layer as usda text
    other_ldi: dict | None = None  # read_ldi of the other plan's LDI side-car (a valid file on its own)
    other_ldi_info_text: list | None = None


def make_base(folder: Path, shot: str = "garden") -> Base:
    """Bake ``shot`` at 16x16 (albedo, tile 8) into ``folder`` (and the same shot one frame later as
    ``other``), read it with every probe and replay it once on the CPU (compiling the kernels)."""
    import examples
    from pxr import Sdf

    from tools import cli

    folder.mkdir(parents=True, exist_ok=True)
    plan, out = folder / f"{STEM}.usdc", folder / "replay" / "out.exr"

    def bake_and_replay() -> int:
        module = examples.SHOTS[shot]
        scene = module.author(folder / "shot.usda")
        common = ["--res", "16x16", "--shading", "albedo", "--tile", "8", "--p", "0.5"]
        for name, extra in ((STEM, []), ("other", ["--frame", str(float(module.FRAME) + 1.0)])):
            with _quiet():
                rc = cli.main(["bake", str(scene), *common, *extra, "-o", str(folder / f"{name}.usdc")])
            if rc != 0:
                return 10 + rc
        out.parent.mkdir(exist_ok=True)
        with _quiet():
            return cli.main(["replay", str(plan), "--backend", "cpu", "-o", str(out)])

    # numba's thread pool must never start in the parent (a forked child could not use it), and
    # baking and replaying run kernels: they run in a child of their own
    rc = _in_child(bake_and_replay)
    if rc != 0:
        raise SystemExit(f"fuzz_readers: baking / replaying {shot} failed (child exit {rc})")
    ref = {name: _normalise(name, fn(plan, folder / f"{STEM}.ldi.exr")) for name, fn in API_PROBES}
    pixels = _replay_pixels(out.parent)
    info_text = _info_lines(folder, plan)
    ldi_info_text = _info_lines(folder, folder / f"{STEM}.ldi.exr")
    layer = Sdf.Layer.FindOrOpen(str(plan))
    attrs = []
    for prim_path in ("/MinwarpPlan", "/MinwarpPlan/FlowModel"):
        spec = layer.GetPrimAtPath(prim_path)
        for a in spec.attributes:
            attrs.append((prim_path, a.name, str(a.typeName)))
    usda = layer.ExportToString()
    base = Base(folder, folder / "other.usdc", ref, pixels, info_text, ldi_info_text, sorted(attrs), usda)
    readers = {name: fn(plan, folder / f"{STEM}.ldi.exr") for name, fn in API_PROBES}
    problems = {name: invariant_problems(name, r) for name, r in readers.items()}
    if any(problems.values()):  # the oracle must accept the valid plan, or every verdict is suspect
        raise SystemExit(f"fuzz_readers: the base plan breaks the invariants: {problems}")
    other = _normalise("read_ldi", _p_read_ldi(None, folder / "other.ldi.exr"))
    if first_difference(other, ref["read_ldi"]) is None:
        raise SystemExit("fuzz_readers: the other plan's LDI equals this one's: a swap would test nothing")
    base.other_ldi = other
    base.other_ldi_info_text = _info_lines(folder, folder / "other.ldi.exr")
    return base


def _in_child(fn) -> int:
    """``fn()`` in a forked child; its return value (an exit status; 99 for an exception)."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 99
        try:
            code = int(fn() or 0)
        except BaseException:  # noqa: BLE001
            traceback.print_exc()
        finally:
            os._exit(code)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def _info_lines(folder: Path, path: Path) -> list:
    from tools import cli

    buf = io.StringIO()
    old, sys.stdout = sys.stdout, buf
    try:
        with _quiet(stdout=False):
            rc = cli.main(["info", str(path)])
    finally:
        sys.stdout = old
    if rc != 0:
        raise SystemExit(f"fuzz_readers: minwarp info {path} failed (exit {rc})")
    return _normalise_info_text(buf.getvalue(), path.parent)


_INFO_DROP = ("file:", "scene_path:", "planning_seconds:", "file_bytes:")


def _normalise_info_text(text: str, folder: Path) -> list:
    """`minwarp info` lines without those that depend on the folder, the file size or timings;
    the plan info's "file_bytes" entry sits inside a dict line, masked there."""
    lines = []
    for line in text.splitlines():
        if line.startswith(_INFO_DROP):
            continue
        line = re.sub(r"'file_bytes': \d+", "'file_bytes': N", line.replace(str(folder), "DIR"))
        lines.append(re.sub(r"^(  - name=[^,]*), reason=.*$", r"\1, reason=...", line))  # free text
    return lines


class _quiet:
    """Send file descriptors 1 (optional) and 2 to /dev/null inside a ``with``."""

    def __init__(self, stdout: bool = True):
        self.fds = (1, 2) if stdout else (2,)

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self.saved = [os.dup(fd) for fd in self.fds]
        null = os.open(os.devnull, os.O_WRONLY)
        for fd in self.fds:
            os.dup2(null, fd)
        os.close(null)

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip(self.fds, self.saved):
            os.dup2(saved, fd)
            os.close(saved)


# --- probes -------------------------------------------------------------------------------------

def _p_info(plan, ldi_path):
    from flowschema import usd_io

    return usd_io.info(plan)


def _p_read_flow(plan, ldi_path):
    from flowschema import usd_io

    return usd_io.read_flow(plan)


def _p_read_plan(plan, ldi_path):
    from flowschema import usd_io

    return usd_io.read_plan(plan)


def _p_read_ldi(plan, ldi_path):
    from flowschema.ldi import Ldi

    return Ldi.read_exr(ldi_path)


API_PROBES = (("info", _p_info), ("read_flow", _p_read_flow), ("read_plan", _p_read_plan),
              ("read_ldi", _p_read_ldi))
_META_DROP = ("file", "scene_path", "planning_seconds", "file_bytes")


def _normalise(probe: str, result):
    """A reader's result as plain data for comparison: dataclasses as dicts, without what depends
    on the mutant's folder (file, resolved scene path), the file size or the timings side-car."""

    def meta(d):
        out = {k: v for k, v in d.items() if k not in _META_DROP}
        if isinstance(out.get("skipped_dimensions"), list):  # the reasons are free text for people
            out["skipped_dimensions"] = [{k: v for k, v in x.items() if k != "reason"} if isinstance(x, dict) else x
                                         for x in out["skipped_dimensions"]]
        return out

    def obj(o, drop=()):
        return {f.name: getattr(o, f.name) for f in dataclasses.fields(o) if f.name not in drop}

    if probe == "info":
        return meta(result)
    def flow_obj(o, drop=()):  # a FlowModel or Plan; the domain's skip reasons are free text
        out = obj(o, drop)
        dom = obj(out["domain"])
        dom["skipped"] = tuple(x[0] if isinstance(x, tuple) and x else x for x in dom["skipped"])  # names only
        out["domain"] = dom
        return out

    if probe == "read_flow":
        ldi, flow, m = result
        return {"ldi": obj(ldi, ("scene_path",)), "flow": flow_obj(flow), "meta": meta(m)}
    if probe == "read_plan":
        ldi, flow, plan, m = result
        return {"ldi": obj(ldi, ("scene_path",)), "flow": flow_obj(flow), "plan": flow_obj(plan, ("planning_seconds",)),
                "meta": meta(m)}
    return obj(result)


def first_difference(a, b, where: str = "") -> str | None:
    """Path of the first difference between two normalised results (NaN equals NaN), or None."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            return f"{where} (type {type(a).__name__} vs {type(b).__name__})"
        fields = lambda o: {f.name: getattr(o, f.name) for f in dataclasses.fields(o)}  # noqa: E731
        return first_difference(fields(a), fields(b), where)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape or x.dtype.kind != y.dtype.kind:
            return f"{where} (shape {x.shape} {x.dtype} vs {y.shape} {y.dtype})"
        try:
            same = np.array_equal(x, y, equal_nan=x.dtype.kind in "fc")
        except TypeError:
            same = np.array_equal(x, y)
        return None if same else where
    if isinstance(a, dict):
        if not isinstance(b, dict) or set(a) != set(b):
            return f"{where} (keys)"
        for k in a:
            d = first_difference(a[k], b[k], f"{where}.{k}")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)):
        if not isinstance(b, (list, tuple)) or len(a) != len(b):
            return f"{where} (length)"
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{where}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return None
    if type(a) is not type(b) and not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        return f"{where} (type {type(a).__name__} vs {type(b).__name__})"
    return None if a == b else where


# --- invariants of what a reader returned ---------------------------------------------------------

def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, np.float64))))


def invariant_problems(probe: str, result) -> list[str]:
    """What is impossible in a read result (a plan the writers can never produce)."""
    if probe == "info":
        return _meta_problems(result)
    if probe == "read_ldi":
        return _ldi_problems(result)
    if probe == "read_flow":
        ldi, flow, meta = result
        return _ldi_problems(ldi) + _flow_problems(flow) + _meta_problems(meta) + _cross_problems(ldi, flow, meta)
    ldi, flow, plan, meta = result
    return (_ldi_problems(ldi) + _flow_problems(flow) + _meta_problems(meta) + _cross_problems(ldi, flow, meta)
            + _plan_problems(plan))


def _ldi_problems(ldi) -> list[str]:
    p = []
    n, h, w = ldi.depth.shape
    cov = ldi.object_id >= 0
    if not (n >= 1 and h >= 1 and w >= 1):
        p.append(f"ldi shape {ldi.depth.shape}")
    for name in ("color", "position", "normal", "albedo", "bary", "irradiance", "visibility"):
        if not _finite(getattr(ldi, name)):
            p.append(f"ldi.{name} not finite")
    d = ldi.depth
    if np.any(cov & ~(np.isfinite(d) & (d > 0))) or np.any(~cov & ~np.isposinf(d)):
        p.append("ldi.depth: covered texel without a finite positive depth or empty texel not inf")
    if np.any(ldi.object_id >= len(ldi.object_paths)) or np.any(ldi.object_id < -1):
        p.append("ldi.object_id out of range of object_paths")
    if np.any((ldi.visibility < 0) | (ldi.visibility > 1)):
        p.append("ldi.visibility outside [0, 1]")
    if len(ldi.light_paths) != len(ldi.light_kinds) or ldi.visibility.shape[-1] != len(ldi.light_paths):
        p.append("ldi lights: paths / kinds / channels disagree")
    c = ldi.camera
    nums = [c.focal_length, c.horizontal_aperture, c.vertical_aperture, c.horizontal_aperture_offset,
            c.vertical_aperture_offset, *c.clipping_range, c.f_stop, c.focus_distance, c.shutter_open,
            c.shutter_close, ldi.time, ldi.frame]
    if not _finite(nums) or not _finite(c.world_from_camera) or np.shape(c.world_from_camera) != (4, 4):
        p.append("ldi camera / time not finite")
    elif not (c.focal_length > 0 and c.horizontal_aperture > 0 and c.vertical_aperture > 0 and c.f_stop >= 0
              and 0 < c.clipping_range[0] < c.clipping_range[1] and c.shutter_open <= c.shutter_close):
        p.append("ldi camera values impossible")
    if abs(ldi.frame) > 1e7 or abs(ldi.time) > 1e7:
        p.append("ldi frame / time absurd")
    return p


def _flow_problems(flow) -> list[str]:
    p = []
    dom = flow.domain
    if not _finite(dom.lo) or not _finite(dom.hi) or not all(lo < hi for lo, hi in zip(dom.lo, dom.hi)):
        p.append("flow.domain ranges not finite lo < hi")
    if flow.pilots.shape[0] < 1 or not _finite(flow.pilots) or np.any(flow.pilots[0] != 0):
        p.append("flow.pilots not finite or pilot 0 is not s = 0")
    elif _finite(dom.lo) and _finite(dom.hi) and (np.any(flow.pilots < np.asarray(dom.lo)) or
                                                   np.any(flow.pilots > np.asarray(dom.hi))):
        p.append("flow.pilots outside the domain")
    v = flow.valid
    if not _finite(flow.root[v]) or not _finite(flow.weights[v]):
        p.append("flow root / weights not finite where valid")
    if not (math.isfinite(flow.kernel_scale) and flow.kernel_scale > 0):
        p.append(f"flow.kernel_scale {flow.kernel_scale}")
    if flow.poly_degree not in (0, 1):
        p.append(f"flow.poly_degree {flow.poly_degree}")
    if math.isinf(flow.condition_number) or flow.condition_number < 0:
        p.append(f"flow.condition_number {flow.condition_number}")
    if not _finite(flow.time_kinks) or list(flow.time_kinks) != sorted(flow.time_kinks):
        p.append("flow.time_kinks not finite / sorted")
    if flow.time_kinks and "time" not in dom.names:
        p.append("flow.time_kinks without a time dimension")
    return p


def _meta_problems(meta) -> list[str]:
    p = []
    if not _finite([meta.get("frame", 0.0), meta.get("time_code", 0.0)]) or abs(meta.get("frame", 0.0)) > 1e7:
        p.append("meta frame / time_code not finite or absurd")
    res = meta.get("resolution", [1, 1])
    if len(res) != 2 or min(res) < 1 or res[0] * res[1] > 1 << 26:
        p.append(f"meta resolution {res}")
    if meta.get("n_pilots", 1) < 1 or meta.get("poly_degree", 0) not in (0, 1):
        p.append("meta n_pilots / poly_degree")
    ks = meta.get("kernel_scale", 1.0)
    if not (math.isfinite(ks) and ks > 0):
        p.append(f"meta kernel_scale {ks}")
    if meta.get("precision", "half") not in ("half", "float"):
        p.append(f"meta precision {meta.get('precision')!r}")
    if meta.get("contents") not in ("plan", "flow"):
        p.append(f"meta contents {meta.get('contents')!r}")
    for d in meta.get("domain", []):
        if not (math.isfinite(d["lo"]) and math.isfinite(d["hi"]) and d["lo"] < d["hi"]):
            p.append(f"meta domain {d}")
    for layer in meta.get("ldi_layers", []):
        if not 0.0 <= layer["coverage"] <= 1.0 or not _finite(layer["depth_range"]):
            p.append(f"meta ldi layer {layer['name']} coverage / depth range")
    if "p" in meta and not (math.isfinite(meta["p"]) and meta["p"] > 0):
        p.append(f"meta p {meta['p']}")
    return p


def _cross_problems(ldi, flow, meta) -> list[str]:
    """The layer and its side-cars must describe the same root image."""
    p = []
    if [ldi.width, ldi.height] != list(meta["resolution"]):
        p.append("LDI resolution differs from the layer's")
    if ldi.frame != meta["frame"] or ldi.time != meta["time_code"]:
        p.append(f"LDI frame/time {ldi.frame}/{ldi.time} differ from the layer's {meta['frame']}/{meta['time_code']}")
    if ldi.camera.prim_path != meta["camera"]:
        p.append("LDI camera differs from the layer's")
    if [x["path"] for x in meta["lights"]] != list(ldi.light_paths):
        p.append("LDI lights differ from the layer's")
    for k, layer in enumerate(meta["ldi_layers"]):
        if k < ldi.layer_count and abs(layer["coverage"] - float(np.mean(ldi.coverage[k]))) > 1e-6:
            p.append(f"LDI layer {k} coverage differs from the layer's minwarp:ldi:layer{k}:coverage")
    if flow.root.shape[1:3] != ldi.depth.shape[1:]:
        p.append("flow and LDI sizes differ")
    return p


def _plan_problems(plan) -> list[str]:
    p = []
    n_s, n_d = plan.samples.shape
    dom = plan.domain
    if n_s < 1 or not _finite(plan.samples) or np.any(plan.samples[0] != 0):
        p.append("plan.samples not finite or sample 0 is not the root")
    elif n_d and (np.any(plan.samples < np.asarray(dom.lo)) or np.any(plan.samples > np.asarray(dom.hi))):
        p.append("plan.samples outside the domain")
    par = plan.parent
    if par.shape != (n_s,) or par[0] != -1 or np.any(par[1:] < 0) or np.any(par[1:] >= np.arange(1, n_s)):
        p.append("plan.parent is not a tree in traversal order")
    else:
        stack: list[int] = []  # replays the traversal: pops before step i, then the top is parent[i]
        for i in range(n_s):
            pops = int(plan.stack_pops[i])
            if pops < 0 or pops > len(stack):
                p.append(f"plan stack underflows at step {i}")
                break
            del stack[len(stack) - pops:]
            if i and (not stack or stack[-1] != par[i]):
                p.append(f"plan stack top is not parent[{i}]")
                break
            if plan.stack_pushes[i]:
                stack.append(i)
    if np.any((plan.stack_pushes != 0) & (plan.stack_pushes != 1)):
        p.append("plan.stack_pushes not 0/1")
    k = plan.cluster_bounds.shape[0]
    if plan.tile_size < 1 or plan.tile_size & (plan.tile_size - 1):
        p.append(f"plan.tile_size {plan.tile_size}")
    if np.any(plan.tile_clusters < -1) or np.any(plan.tile_clusters >= k):
        p.append("plan.tile_clusters out of range")
    if not _finite(plan.cluster_bounds) or np.any(plan.cluster_bounds < 0):
        p.append("plan.cluster_bounds not finite / negative")
    if np.any((plan.cluster_updates != 0) & (plan.cluster_updates != 1)):
        p.append("plan.cluster_updates not 0/1")
    indptr, indices, values = plan.aggregation
    if (indptr.shape != (n_s + 1,) or indptr[0] != 0 or indptr[-1] != len(indices) or np.any(np.diff(indptr) < 0)
            or np.any(indices < 0) or np.any(indices >= plan.n_outputs)):
        p.append("plan.aggregation is not a CSR matrix over the outputs")
    if not _finite(values) or np.any(np.asarray(values) < 0):
        p.append("plan.aggregation values not finite / negative")
    if not (math.isfinite(plan.p) and plan.p > 0) or not _finite(plan.b) or np.any(plan.b < 0):
        p.append(f"plan.p / b not finite positive (p = {plan.p})")
    if plan.n_outputs < 1 or any(o.kind not in ("single", "stereo", "lightfield", "upsample") for o in plan.outputs):
        p.append("plan.outputs empty or of an unknown kind")
    return p


# --- mutations ----------------------------------------------------------------------------------

def _pick_kind(rng) -> str:
    names, weights = zip(*KINDS)
    return str(rng.choice(names, p=np.asarray(weights) / sum(weights)))


def _position(rng, n: int, file_kind: str) -> int:
    """A byte position, half the time in the header (EXR: first 1 KiB; usdc: the 88-byte
    bootstrap or the table of contents in the last quarter)."""
    if n <= 1:
        return 0
    r = rng.random()
    if r < 0.5:
        return int(rng.integers(0, n))
    if file_kind == "usdc" and r < 0.75:
        return int(rng.integers(max(0, n - n // 4), n))
    return int(rng.integers(0, min(n, 88 if file_kind == "usdc" else 1024)))


def mutate_bytes(rng, data: bytes, file_kind: str) -> tuple[bytes, dict]:
    """One byte-level mutation of ``data``; returns (new bytes, description)."""
    b = bytearray(data)
    n = len(b)
    op = str(rng.choice(["bitflip", "truncate", "run", "random", "insert", "delete", "duplicate", "zero_header"],
                        p=[0.3, 0.1, 0.12, 0.12, 0.08, 0.08, 0.1, 0.1]))
    d = {"op": op}
    if op == "bitflip":
        flips = []
        for _ in range(int(rng.integers(1, 9))):
            i, bit = _position(rng, n, file_kind), int(rng.integers(0, 8))
            b[i] ^= 1 << bit
            flips.append([i, bit])
        d["flips"] = flips
    elif op == "truncate":
        cut = int(rng.choice([0, 4, 8, 88, int(rng.integers(0, n)), n - 1, n - int(rng.integers(1, 64))]))
        cut = max(0, min(cut, n - 1))
        b = b[:cut]
        d["length"] = cut
    elif op in ("run", "random", "zero_header"):
        if op == "zero_header":
            start, length = 0, int(rng.choice([4, 8, 16, 88, 256, 1024]))
            value = 0
        else:
            start, length = _position(rng, n, file_kind), int(rng.integers(1, 65))
            value = int(rng.choice([0, 0xFF, 0x7F, 0x80, int(rng.integers(0, 256))]))
        end = min(n, start + length)
        if op == "random":
            b[start:end] = rng.integers(0, 256, end - start, dtype=np.uint8).tobytes()
        else:
            b[start:end] = bytes([value]) * (end - start)
        d.update(start=start, length=end - start, value=None if op == "random" else value)
    elif op == "insert":
        at, length = _position(rng, n, file_kind), int(rng.integers(1, 65))
        b[at:at] = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
        d.update(at=at, length=length)
    elif op == "delete":
        at, length = _position(rng, n, file_kind), int(rng.integers(1, 65))
        del b[at:at + length]
        d.update(at=at, length=length)
    else:  # duplicate a chunk somewhere else (or right after itself)
        start, length = _position(rng, n, file_kind), int(rng.integers(4, 257))
        chunk = bytes(b[start:start + length])
        at = start + len(chunk) if rng.random() < 0.5 else _position(rng, n, file_kind)
        b[at:at] = chunk
        d.update(start=start, length=len(chunk), at=at)
    return bytes(b), d


#: attributes where any value is a valid plan (value mutations leave them alone): the seed, free
#: text, and the scene path, which the readers record but never open
_FREE = {"minwarp:plan:seed", "minwarp:domain:skippedReasons", "minwarp:scene"}
_ZERO_OK = {"minwarp:flow:polyDegree"}  # 0 is a valid degree
_ANY_FINITE = {"minwarp:frame", "minwarp:timeCode"}  # any finite frame is valid (|frame| < 1e300)
_ANY_POSITIVE = {"minwarp:flow:conditionNumber"}  # any condition number >= 0 (and NaN: "not known")
_NUMERIC = ("int", "float", "double", "half", "uint", "int64", "uint64")


def mutate_value(rng, base: Base, work: Path) -> dict:
    """One edit of ``work/plan.usdc`` through pxr.Sdf (or a swapped side-car file); the description."""
    from pxr import Sdf

    layer_path = work / f"{STEM}.usdc"
    layer = Sdf.Layer.FindOrOpen(str(layer_path))
    op = str(rng.choice(["number", "array_element", "array_length", "wrong_type", "delete_attr",
                         "delete_value", "string", "asset", "structure", "time_samples", "foreign_file"],
                        p=[0.14, 0.14, 0.12, 0.12, 0.08, 0.05, 0.08, 0.08, 0.08, 0.03, 0.08]))
    d = {"op": op}
    attrs = base.attrs

    def pick(pred):
        choices = [a for a in attrs if pred(a[2]) and a[1] not in _FREE]
        prim_path, name, type_name = choices[int(rng.integers(0, len(choices)))]
        d.update(prim=prim_path, attr=name, type=type_name)
        return layer.GetAttributeAtPath(f"{prim_path}.{name}"), type_name

    def bad_number(type_name, element=False):
        """A value no plan can hold in attribute d["attr"] (never one a valid plan could carry)."""
        name = d["attr"]
        if type_name.startswith(("int", "uint")):
            if element:  # indices, counts, 0/1 flags: -1 is valid in tileClusters, 0..n in most
                return int(rng.choice([-2, -2**31, 2**31 - 1, 1 << 20]))
            return int(rng.choice([-1, -2**31, 2**31 - 1, 1 << 20, 7] + ([0] if name not in _ZERO_OK else [])))
        if name in _ANY_FINITE:
            return float(rng.choice([math.nan, math.inf, -math.inf, 1e308, -1e308]))
        if name in _ANY_POSITIVE:
            return float(rng.choice([-1.0, -math.inf, -1e308]))
        return float(rng.choice([math.nan, math.inf, -math.inf, 1e308, -1e308, -1.0] + ([] if element else [0.0])))

    if op == "number":
        spec, t = pick(lambda t: t.split("[")[0] in _NUMERIC and not t.endswith("[]"))
        value = bad_number(t)
        spec.default = value
        d["value"] = repr(value)
    elif op == "array_element":
        spec, t = pick(lambda t: t.endswith("[]") and t[:-2] in _NUMERIC or t in ("float2", "int2", "double2[]"))
        v = spec.default
        if t.endswith("[]") and len(v):
            arr = list(v)
            i = int(rng.integers(0, len(arr)))
            elem_t = t[:-2]
            if elem_t == "double2":
                arr[i] = (bad_number("double", True), arr[i][1])
            else:
                arr[i] = bad_number(elem_t, True)
            spec.default = type(v)(arr)
            d.update(index=i, value=repr(arr[i]))
        elif not t.endswith("[]"):
            value = bad_number(t, True)
            vec = list(v)
            vec[int(rng.integers(0, len(vec)))] = value
            spec.default = type(v)(*vec)
            d.update(value=repr(value))
        else:
            spec.default = type(v)([bad_number(t[:-2], True)] if t[:-2] != "double2" else [])
            d.update(value="one bad element into an empty array")
    elif op == "array_length":
        spec, t = pick(lambda t: t.endswith("[]"))
        v = list(spec.default)
        how = str(rng.choice(["drop_last", "append", "empty", "double"]))
        if how == "drop_last":
            v = v[:-1]
        elif how == "append":
            v = v + [v[-1] if v else _zero(t)]
        elif how == "empty":
            v = []
        else:
            v = v + v
        spec.default = type(spec.default)(v)
        d.update(how=how, length=len(v))
    elif op == "wrong_type":
        spec, t = pick(lambda t: True)
        value = spec.default
        new_t = str(rng.choice(["int", "double", "float", "string", "token", "bool", "int[]", "double[]",
                                "string[]", "asset", "float2", "half", "matrix4d"]))
        if new_t == t:
            new_t = "string" if t != "string" else "int"
        prim_spec = layer.GetPrimAtPath(d["prim"])
        prim_spec.RemoveProperty(spec)
        new = Sdf.AttributeSpec(prim_spec, d["attr"], Sdf.ValueTypeNames.Find(new_t))
        new.default = _convert(value, new_t)
        d.update(new_type=new_t, value=repr(new.default)[:80])
    elif op == "delete_attr":
        spec, _ = pick(lambda t: True)
        layer.GetPrimAtPath(d["prim"]).RemoveProperty(spec)
    elif op == "delete_value":
        spec, _ = pick(lambda t: True)
        spec.ClearDefaultValue()
    elif op == "string":
        spec, t = pick(lambda t: t in ("string", "token", "string[]", "token[]"))
        bad = "" if d["attr"] == "minwarp:outputs:names" else str(rng.choice(["", " ", "surface:99", "shadow:0:-1", "surface:01", "layer9", "flow", "plan",
                              "\u00e9\u4e2d", "x" * 5000, "nan", "-1", "../../etc/passwd", "{not json", "null",
                              "/World/Nowhere", "half\x00"]))
        if t.endswith("[]"):
            v = list(spec.default)
            how = str(rng.choice(["replace", "append", "empty", "duplicate"]))
            if how == "replace" and v:
                v[int(rng.integers(0, len(v)))] = bad
            elif how == "duplicate" and v:
                v = v + [v[0]]
            elif how == "empty":
                v = []
            else:
                v = v + [bad]
            spec.default = type(spec.default)(v)
            d.update(how=how)
        else:
            spec.default = bad
        d["value"] = repr(bad)[:40]
    elif op == "asset":
        spec, t = pick(lambda t: t == "asset")  # side-car paths (minwarp:scene is only recorded)
        choices = ["./plan.flow.exr", "./plan.ldi.exr", "./plan.usdc", "./other.ldi.exr", "./other.flow.exr",
                   "", "./missing.exr", "/dev/null", "/dev/zero", "./", "../plan.ldi.exr", "./shot.usda",
                   str(base.other.with_name("other.ldi.exr")), str(base.other.with_name("other.flow.exr"))]
        target = str(rng.choice(choices))
        for name in ("other.ldi.exr", "other.flow.exr"):
            shutil.copyfile(base.folder / name, work / name)
        spec.default = Sdf.AssetPath(target)
        d["value"] = target.replace(str(base.folder), "BASE")
    elif op == "structure":
        how = str(rng.choice(["plan_type", "flow_type", "delete_flow", "second_flow", "default_prim",
                              "drop_api", "extra_api", "reorder_api", "rename_api"]))
        plan = layer.GetPrimAtPath("/MinwarpPlan")
        apis = list(plan.GetInfo("apiSchemas").GetAddedOrExplicitItems()) if plan.HasInfo("apiSchemas") else []
        if how == "plan_type":
            type_name = str(rng.choice(["Xform", "", "MinwarpFlowModel_1", "MinwarpPlan_2"]))
            if type_name:
                plan.typeName = type_name
            else:  # Sdf refuses an empty type name: a typeless prim has none authored
                plan.ClearInfo("typeName")
        elif how == "flow_type":
            layer.GetPrimAtPath("/MinwarpPlan/FlowModel").typeName = str(rng.choice(["Scope", "MinwarpPlan_1"]))
        elif how == "delete_flow":
            del plan.nameChildren["FlowModel"]
        elif how == "second_flow":
            Sdf.CopySpec(layer, "/MinwarpPlan/FlowModel", layer, "/MinwarpPlan/FlowModel2")
        elif how == "default_prim":
            layer.defaultPrim = str(rng.choice(["Nowhere", "FlowModel", ""]))
        else:
            if how == "drop_api" and apis:
                apis.pop(int(rng.integers(0, len(apis))))
            elif how == "extra_api":
                apis.append(f"MinwarpLdiLayerAPI_1:layer{len(apis) + int(rng.integers(0, 3))}")
            elif how == "reorder_api" and len(apis) > 1:
                apis = apis[::-1]
            elif how == "rename_api" and apis:
                apis[0] = str(rng.choice(["MinwarpLdiLayerAPI_1:layerX", "MinwarpLdiLayerAPI_1:layer-1",
                                          "MinwarpLdiLayerAPI_1:layer01", "MinwarpLdiLayerAPI_1"]))
            plan.SetInfo("apiSchemas", Sdf.TokenListOp.CreateExplicit(apis))
        d["how"] = how
    elif op == "time_samples":
        spec, t = pick(lambda t: t.split("[")[0] in _NUMERIC and not t.endswith("[]"))
        layer.SetTimeSample(spec.path, 0.0, bad_number(t))
        layer.SetTimeSample(spec.path, 1001.0, bad_number(t))
        if rng.random() < 0.5:
            spec.ClearDefaultValue()
            d["default"] = "cleared"
    else:  # foreign_file: another plan's side-car copied over this one's, or both side-cars swapped
        how = str(rng.choice(["other_ldi", "other_flow", "other_both", "swap_names"]))
        if how in ("other_ldi", "other_both"):
            shutil.copyfile(base.folder / "other.ldi.exr", work / f"{STEM}.ldi.exr")
        if how in ("other_flow", "other_both"):
            shutil.copyfile(base.folder / "other.flow.exr", work / f"{STEM}.flow.exr")
        if how == "swap_names":
            a, b = work / f"{STEM}.ldi.exr", work / f"{STEM}.flow.exr"
            tmp = work / "swap.tmp"
            a.rename(tmp)
            b.rename(a)
            tmp.rename(b)
        d["how"] = how
        return d
    if not layer.Save():
        raise RuntimeError("Sdf could not save the mutated layer")
    return d


def _zero(t: str):
    from pxr import Gf

    if t.startswith("double2"):
        return Gf.Vec2d(0, 0)
    if t.startswith(("string", "token")):
        return ""
    return 0


def _convert(value, new_t: str):
    """``value`` forced into type ``new_t`` (a plausible wrong-type value, never a crash)."""
    from pxr import Gf, Sdf

    def first_number():
        try:
            if hasattr(value, "__len__") and not isinstance(value, str):
                x = value[0] if len(value) else 0
                return float(x[0]) if hasattr(x, "__len__") and not isinstance(x, str) else float(x)
            return float(value) if not isinstance(value, (str, Sdf.AssetPath)) else 1.0
        except (TypeError, ValueError):
            return 1.0

    x = first_number()
    if new_t in ("int", "half", "double", "float"):
        return int(x) if new_t == "int" and math.isfinite(x) else x
    if new_t == "bool":
        return bool(x)
    if new_t in ("string", "token"):
        return str(value)[:200]
    if new_t == "asset":
        return Sdf.AssetPath(str(value)[:200])
    if new_t == "float2":
        return Gf.Vec2f(x, x)
    if new_t == "matrix4d":
        return Gf.Matrix4d(x)
    if new_t == "string[]":
        return [str(value)[:200]]
    if hasattr(value, "__len__") and not isinstance(value, str):
        try:
            nums = [float(v) for v in value]
        except (TypeError, ValueError):
            nums = [x]
    else:
        nums = [x]
    return [int(v) if math.isfinite(v) else 0 for v in nums] if new_t == "int[]" else nums


_TOKEN = re.compile(r'"(?:[^"\\\n]|\\.)*"|@[^@\n]*@|-?(?:\d+\.?\d*(?:e[+-]?\d+)?|inf|nan)\b|[A-Za-z_][\w:]*|[^\s\w]')


def mutate_text(rng, text: str) -> tuple[str, dict]:
    """One token- or line-level mutation of the usda text."""
    tokens = list(_TOKEN.finditer(text))
    op = str(rng.choice(["number", "delete_token", "duplicate_token", "swap_ident", "swap_string", "delete_line",
                         "duplicate_line", "swap_lines", "junk", "truncate"],
                        p=[0.25, 0.1, 0.08, 0.12, 0.1, 0.1, 0.07, 0.06, 0.07, 0.05]))
    d = {"op": op}

    def replace(m, new):
        d.update(offset=m.start(), old=m.group(0)[:40], new=new[:40])
        return text[:m.start()] + new + text[m.end():]

    numbers = [m for m in tokens if re.fullmatch(r"-?(\d|inf|nan)[\w.+-]*", m.group(0))]
    idents = [m for m in tokens if re.fullmatch(r"[A-Za-z_][\w:]*", m.group(0))]
    strings = [m for m in tokens if m.group(0)[0] in "\"@"]
    lines = text.split("\n")
    if op == "number" and numbers:
        m = numbers[int(rng.integers(0, len(numbers)))]
        return replace(m, str(rng.choice(["nan", "inf", "-inf", "1e309", "-1", "0", "-0", "2147483648",
                                          "99999999999999999999", "1e-320", "0x10", "1.5", "abc", ""]))), d
    if op == "delete_token" and tokens:
        return replace(tokens[int(rng.integers(0, len(tokens)))], ""), d
    if op == "duplicate_token" and tokens:
        m = tokens[int(rng.integers(0, len(tokens)))]
        return replace(m, m.group(0) + " " + m.group(0)), d
    if op == "swap_ident" and idents:
        m = idents[int(rng.integers(0, len(idents)))]
        return replace(m, idents[int(rng.integers(0, len(idents)))].group(0)), d
    if op == "swap_string" and strings:
        m = strings[int(rng.integers(0, len(strings)))]
        return replace(m, strings[int(rng.integers(0, len(strings)))].group(0)), d
    if op in ("delete_line", "duplicate_line", "swap_lines"):
        i, j = int(rng.integers(0, len(lines))), int(rng.integers(0, len(lines)))
        d.update(line=i + 1, text=lines[i].strip()[:60])
        if op == "delete_line":
            del lines[i]
        elif op == "duplicate_line":
            lines.insert(i, lines[i])
        else:
            lines[i], lines[j] = lines[j], lines[i]
            d["with_line"] = j + 1
        return "\n".join(lines), d
    if op == "junk":
        at = int(rng.integers(0, len(text)))
        junk = str(rng.choice(["{", "}", "(", ")", "[", "]", '"', "@", "=", ",", "#", "\x00", "\u00ff", "\n\n"]))
        d.update(offset=at, new=repr(junk))
        return text[:at] + junk + text[at:], d
    cut = int(rng.integers(0, len(text)))
    d.update(op="truncate", length=cut)
    return text[:cut], d


def build_mutant(seed: int, index: int, base: Base, work: Path) -> tuple[Path, Path, dict]:
    """Write mutant ``index`` of ``seed`` into the empty folder ``work``: (layer, LDI side-car, description)."""
    rng = np.random.default_rng([seed, index])
    for name in (f"{STEM}.usdc", f"{STEM}.ldi.exr", f"{STEM}.flow.exr", f"{STEM}.timings.json", "shot.usda"):
        shutil.copyfile(base.folder / name, work / name)
    kind = _pick_kind(rng)
    layer, ldi = work / f"{STEM}.usdc", work / f"{STEM}.ldi.exr"
    if kind.startswith("bytes:"):
        which = kind.split(":")[1]
        target = {"usdc": layer, "ldi": ldi, "flow": work / f"{STEM}.flow.exr"}[which]
        data, d = mutate_bytes(rng, target.read_bytes(), "usdc" if which == "usdc" else "exr")
        target.write_bytes(data)
    elif kind == "value":
        d = mutate_value(rng, base, work)
    else:
        text, d = mutate_text(rng, base.usda)
        layer.unlink()
        layer = work / f"{STEM}.usda"
        layer.write_text(text, encoding="utf-8", errors="surrogateescape")
    return layer, ldi, {"kind": kind, **d}


# --- the child ----------------------------------------------------------------------------------

def _frame_of(tb) -> tuple[str | None, str | None]:
    """(top minwarp frame, innermost frame) of a traceback as 'path:line in func'."""
    frames = traceback.extract_tb(tb)
    top = None
    for f in frames:
        path = os.path.abspath(f.filename)
        if path.startswith(str(REPO)) and not path.endswith(("fuzz_readers.py", "tools/cli.py")):
            top = f"{os.path.relpath(path, REPO)}:{f.lineno} in {f.name}"
    last = frames[-1] if frames else None
    inner = f"{last.filename}:{last.lineno} in {last.name}" if last else None
    return top, inner


def _reader_frame(tb) -> str | None:
    """The innermost flowschema/ frame: the reader line that let the exception through."""
    found = None
    for f in traceback.extract_tb(tb):
        path = os.path.abspath(f.filename)
        if path.startswith(str(REPO / "flowschema")):
            found = f"{os.path.relpath(path, REPO)}:{f.lineno} in {f.name}"
    return found


class _Capture:
    """Capture file descriptors 1 and 2 (and sys.stdout / sys.stderr) into files during a ``with``."""

    def __init__(self, folder: Path, name: str):
        self.paths = (folder / f".{name}.out", folder / f".{name}.err")

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self.saved = [os.dup(1), os.dup(2)]
        for fd, path in zip((1, 2), self.paths):
            f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip((1, 2), self.saved):
            os.dup2(saved, fd)
            os.close(saved)
        self.out, self.err = (p.read_text(errors="replace") for p in self.paths)


def _exception(err: BaseException) -> dict:
    top, inner = _frame_of(err.__traceback__)
    return {"class": "traceback", "type": type(err).__name__, "message": str(err)[:300], "top": top,
            "reader": _reader_frame(err.__traceback__), "inner": inner}


def _api_probe(name, fn, layer, ldi_path, work: Path, base: Base, mutation: dict) -> dict:
    """One public reader on the mutant; raw lines the C++ libraries print are kept as ``stderr``."""
    from usd_plugin.errors import MinwarpError

    try:
        with _Capture(work, name) as cap:
            try:
                result, err = fn(layer, ldi_path), None
            except MinwarpError as e:
                result, err = None, e
    except Exception as e:  # noqa: BLE001  (what is being measured)
        return _exception(e)
    if err is not None:
        out = {"class": "clean_error", "message": str(err)[:300]}
    else:
        out = _judge(name, result, base, mutation)
    noise = [line[:160] for line in cap.err.splitlines() if line.strip()]
    if noise:
        out["stderr"] = noise[:4]
        if out["class"] == "silent_change" and any("EXR_ERR" in line or "Exception raised" in line for line in noise):
            # OpenEXR said it could not decode part of the file, and the read still succeeded
            out["class"] = "wrong_success"
            out["problems"] = ["OpenEXR reported a decode error on stderr, the read succeeded"] + out["problems"]
    return out


def _judge(name: str, result, base: Base, mutation: dict) -> dict:
    """accepted_same / wrong_success / silent_change for a read that succeeded."""
    try:
        got, expect = _normalise(name, result), base.ref[name]
        if name == "info" and mutation.get("op") == "asset":  # info reports asset paths, opens no side-car
            got, expect = _without_asset_paths(got), _without_asset_paths(expect)
        if name == "read_ldi" and _foreign_ldi(mutation):  # another plan's LDI is a valid LDI on its own
            expect = base.other_ldi
        diff = first_difference(got, expect)
    except Exception as err:  # noqa: BLE001  (a result the comparison cannot even walk: not the original)
        diff = f"(uncomparable: {type(err).__name__}: {err})"
    if diff is None:
        return {"class": "accepted_same"}
    try:
        problems = invariant_problems(name, result)
    except Exception as err:  # noqa: BLE001  (a result whose invariants cannot be checked is broken)
        problems = [f"invariant check failed: {type(err).__name__}: {err}"[:200]]
    always_invalid = mutation["kind"] == "value"
    cls = "wrong_success" if problems or always_invalid else "silent_change"
    return {"class": cls, "difference": diff[:200], "problems": problems[:3]}


def _foreign_ldi(mutation: dict) -> bool:
    return mutation.get("op") == "foreign_file" and mutation.get("how") in ("other_ldi", "other_both")


def _without_asset_paths(info: dict) -> dict:
    return {**info, "ldi_layers": [{k: v for k, v in x.items() if k != "file"} for x in info.get("ldi_layers", [])]}


def _cli_probe(name: str, argv: list, work: Path, base: Base, mutation: dict) -> dict:
    from tools import cli

    try:
        with _Capture(work, name) as cap:
            try:
                rc = cli.main(argv)
            except SystemExit as err:
                rc = err.code if isinstance(err.code, int) else 1
    except Exception as err:  # noqa: BLE001
        out = _exception(err)
        return out
    err_lines = [line for line in cap.err.splitlines() if line.strip()]
    if rc == 2:
        if len(err_lines) == 1 and err_lines[0].startswith("minwarp: "):
            return {"class": "clean_error", "message": err_lines[0][:300]}
        return {"class": "noisy_error", "stderr": [line[:200] for line in err_lines[:6]],
                "stderr_lines": len(err_lines)}
    if rc != 0:
        return {"class": "traceback", "type": f"exit {rc}", "message": " | ".join(err_lines[-3:])[:300],
                "top": None, "inner": None}
    if name == "cli_replay":
        pixels = _replay_pixels(work / "replay")
        diff = first_difference(pixels, base.replay_pixels, "replay")
    else:
        target = argv[1]
        expect = base.ldi_info_text if target.endswith(".exr") else base.info_text
        if target.endswith(".exr") and _foreign_ldi(mutation):
            expect = base.other_ldi_info_text
        got = _normalise_info_text(cap.out, work)
        if mutation.get("op") == "asset":  # info reports asset paths, opens no side-car
            got = [re.sub(r"file=[^,]*, ", "", x) for x in got]
            expect = [re.sub(r"file=[^,]*, ", "", x) for x in expect]
        diff = None if got == expect else next(
            (f"line {i}: {a[:80]!r}" for i, (a, b) in enumerate(zip(got, expect)) if a != b), "line count")
    if diff is None:
        return {"class": "accepted_same"}
    decode_error = any("EXR_ERR" in line or "Exception raised" in line for line in err_lines)
    cls = "wrong_success" if mutation["kind"] == "value" or decode_error else "silent_change"
    return {"class": cls, "difference": diff[:200],
            "problems": ["OpenEXR reported a decode error on stderr, the command succeeded"] if decode_error else [],
            "stderr": [line[:160] for line in err_lines[:4]]}


def _replay_pixels(folder: Path) -> dict:
    import OpenEXR

    out = {}
    for f in sorted(folder.glob("*.exr")):
        with OpenEXR.File(str(f), separate_channels=True) as exr:
            out[f.name] = {k: np.array(c.pixels) for k, c in exr.parts[0].channels.items()}
    return out


def run_child(seed: int, index: int, base: Base, work: Path, replay: bool, timeout: float = 60.0,
              memory_mb: int = 4096) -> None:
    """Build mutant ``index``, run every probe, write ``work/.result.json``; never returns.

    The child's address space may grow by ``memory_mb`` MiB past what it inherited: a mutant that
    asks for a huge allocation gets a MemoryError (or the C++ equivalent), not the machine's memory."""
    code = 0
    try:
        import resource

        inherited = int(Path("/proc/self/statm").read_text().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        limit = inherited + memory_mb * (1 << 20)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        os.setpgid(0, 0)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        fault = open(work / ".fault.txt", "w")
        faulthandler.enable(file=fault, all_threads=False)
        faulthandler.dump_traceback_later(max(1.0, 0.9 * timeout - 1.0), file=fault)  # where a hang hangs
        stage = os.open(work / ".stage", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)

        def mark(text: str) -> None:
            os.lseek(stage, 0, 0)
            os.ftruncate(stage, 0)
            os.write(stage, text.encode())

        mark("mutate")
        layer, ldi, mutation = build_mutant(seed, index, base, work)
        (work / ".mutation.json").write_text(json.dumps(mutation, default=str))
        probes = {}
        # the commands first: if a library reader below crashes the child, what they said is kept
        mark("cli_info")
        probes["cli_info"] = _cli_probe("cli_info", ["info", str(layer)], work, base, mutation)
        if mutation["kind"] in ("bytes:ldi",) or mutation.get("how") in ("other_ldi", "other_both", "swap_names"):
            mark("cli_info_ldi")
            probes["cli_info_ldi"] = _cli_probe("cli_info_ldi", ["info", str(ldi)], work, base, mutation)
        if replay:
            mark("cli_replay")
            (work / "replay").mkdir()
            probes["cli_replay"] = _cli_probe(
                "cli_replay", ["replay", str(layer), "--backend", "cpu", "-o", str(work / "replay" / "out.exr")],
                work, base, mutation)
        (work / ".cli.json").write_text(json.dumps(probes, default=str))
        for name, fn in API_PROBES:
            mark(name)
            probes[name] = _api_probe(name, fn, layer, ldi, work, base, mutation)
        for cli_name, api_name in (("cli_info", "info"), ("cli_info_ldi", "read_ldi")):
            # the command prints what the API read: the API's invariant verdict applies to it too
            c, a = probes.get(cli_name), probes[api_name]
            if c and c["class"] == "silent_change" and a["class"] == "wrong_success":
                c.update({"class": "wrong_success", "problems": a.get("problems", [])})
        mark("done")
        (work / ".result.json").write_text(json.dumps({"mutation": mutation, "probes": probes}, default=str))
    except BaseException:  # noqa: BLE001  (a harness failure: reported as such by the parent)
        try:
            (work / ".harness_error.txt").write_text(traceback.format_exc())
        except Exception:  # noqa: BLE001
            pass
        code = 3
    finally:
        os._exit(code)


# --- the parent ---------------------------------------------------------------------------------

def _signature(outcome: dict) -> str:
    """A cause: exception type, top minwarp frame and message, numbers and paths masked."""
    if outcome["class"] in ("wrong_success", "silent_change"):
        msg = outcome.get("difference", "")
    else:
        msg = outcome.get("message") or " | ".join(outcome.get("stderr", []))
    msg = re.sub(r"(/[\w.\-\[\]]+)+", "PATH", msg)
    msg = re.sub(r"0x[0-9a-fA-F]+|-?\d+(\.\d+)?(e[+-]?\d+)?", "N", msg)
    msg = re.sub(r"'[^']{40,}'", "'...'", msg)
    where = outcome.get("top") or outcome.get("inner") or ""
    if outcome.get("reader") and outcome["reader"] != where:
        where += f" (via {outcome['reader']})"
    parts = [outcome["class"], outcome.get("type", ""), where, msg[:160]]
    if outcome["class"] in ("wrong_success", "silent_change"):
        parts.append(";".join(p.split(":")[0][:60] for p in outcome.get("problems", [])))
    return " | ".join(p for p in parts if p)


def _crash_outcome(work: Path, status: int | None, timed_out: bool) -> dict:
    stage = (work / ".stage").read_text() if (work / ".stage").exists() else "?"
    fault = (work / ".fault.txt").read_text(errors="replace") if (work / ".fault.txt").exists() else ""
    frames = [line.strip() for line in fault.splitlines() if line.strip().startswith("File ")]
    minwarp_frames = [f for f in frames if str(REPO) in f and "fuzz_readers.py" not in f]
    top = minwarp_frames[0].replace(str(REPO) + "/", "") if minwarp_frames else (frames[0] if frames else None)
    if timed_out:
        return {"class": "timeout", "probe": stage, "top": top}
    harness = work / ".harness_error.txt"
    if harness.exists():
        return {"class": "harness_error", "probe": stage, "message": harness.read_text()[-600:]}
    if status is not None and os.WIFSIGNALED(status):
        sig = signal.Signals(os.WTERMSIG(status)).name
    else:
        sig = f"exit {os.WEXITSTATUS(status) if status is not None else '?'} without a result"
    first = fault.strip().splitlines()[0] if fault.strip() else ""
    return {"class": "crash", "type": sig, "probe": stage, "top": top, "message": first[:200]}


def _fork_safe_numba() -> None:
    """numba's parallel kernels on the fork-safe ``workqueue`` layer, one thread: GNU OpenMP kills a
    forked child that uses it ("fork() called from a process already using GNU OpenMP")."""
    import numba
    from numba.np.ufunc import parallel

    if parallel._is_initialized and numba.threading_layer() != "workqueue":
        raise SystemExit(f"fuzz_readers: numba already runs on {numba.threading_layer()!r} threads in this "
                         f"process, which forked children cannot use; run the fuzzer in a fresh process")
    numba.config.THREADING_LAYER = "workqueue"
    numba.config.NUMBA_NUM_THREADS = 1


def run(inputs: int, seed: int, out: Path, jobs: int = 2, replay_every: int = 10, timeout: float = 60.0,
        only: list[int] | None = None, keep: bool = False, shot: str = "garden", memory_mb: int = 4096,
        log=print) -> dict:
    """Fuzz ``inputs`` mutants of seed ``seed`` (or the indices ``only``); returns the summary (also
    written to ``out/summary.json``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _fork_safe_numba()
    import flowschema  # noqa: F401  (registers the schema before any stage is opened)
    import gpu.cpu  # noqa: F401  (the CPU executor, compiled once here: the children inherit it)
    import OpenEXR  # noqa: F401
    from flowschema import usd_io  # noqa: F401
    from tools import bake, cli  # noqa: F401

    from numba.np.ufunc import parallel

    t0 = time.perf_counter()
    base = make_base(out / "base", shot)
    assert not parallel._is_initialized, "numba's thread pool started in the parent"
    setup_s = time.perf_counter() - t0
    scratch = Path(tempfile.mkdtemp(prefix="minwarp-fuzz-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    indices = list(only) if only else list(range(inputs))
    summary = {
        "seed": seed, "inputs": len(indices), "shot": shot, "replay_every": replay_every, "timeout_s": timeout,
        "jobs": jobs, "memory_mb": memory_mb, "classes": {c: 0 for c in CLASSES}, "harness_errors": 0, "by_kind": {}, "by_probe": {},
        "groups": {}, "examples": {c: [] for c in BAD},
    }
    kept = out / "examples"
    running: dict[int, tuple[int, Path, float]] = {}

    def stop(signum, frame):  # SIGTERM (and SIGINT, ignored in background jobs) end the run cleanly
        raise SystemExit(f"fuzz_readers: stopped by signal {signum}")

    signal.signal(signal.SIGTERM, stop)
    done = 0
    t_run = time.perf_counter()
    last_log = t_run
    todo = list(indices)
    try:
        while todo or running:
            while todo and len(running) < jobs:
                index = todo.pop(0)
                work = scratch / f"m{index}"
                work.mkdir()
                replay = replay_every > 0 and index % replay_every == 0
                pid = os.fork()
                if pid == 0:
                    run_child(seed, index, base, work, replay, timeout, memory_mb)
                try:
                    os.setpgid(pid, pid)  # also done by the child: whichever runs first
                except (PermissionError, ProcessLookupError):
                    pass
                running[pid] = (index, work, time.perf_counter())
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                now = time.perf_counter()
                for p, (index, work, start) in list(running.items()):
                    if now - start > timeout:
                        try:
                            os.killpg(p, signal.SIGKILL)
                        except ProcessLookupError:
                            pass
                        os.waitpid(p, 0)
                        del running[p]
                        _record(summary, seed, index, work, None, True, kept, keep)
                        done += 1
                time.sleep(0.002)
                continue
            if pid not in running:
                continue
            index, work, _ = running.pop(pid)
            _record(summary, seed, index, work, status, False, kept, keep)
            done += 1
            if time.perf_counter() - last_log > 30:
                last_log = time.perf_counter()
                rate = done / (last_log - t_run)
                log(f"fuzz_readers: {done}/{len(indices)} inputs, {rate:.1f}/s, "
                    + ", ".join(f"{c} {n}" for c, n in summary["classes"].items() if n))
    finally:
        for p in running:
            try:
                os.killpg(p, signal.SIGKILL)
                os.waitpid(p, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
        shutil.rmtree(scratch, ignore_errors=True)
    elapsed = time.perf_counter() - t_run
    summary["seconds"] = {"setup": round(setup_s, 2), "fuzz": round(elapsed, 2)}
    summary["inputs_per_s"] = round(done / max(elapsed, 1e-9), 2)
    summary["groups"] = dict(sorted(summary["groups"].items(), key=lambda kv: -kv[1]["count"]))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary


def _record(summary: dict, seed: int, index: int, work: Path, status, timed_out: bool, kept: Path,
            keep: bool) -> None:
    result_path = work / ".result.json"
    if not timed_out and result_path.exists() and status is not None and os.WIFEXITED(status) \
            and os.WEXITSTATUS(status) == 0:
        result = json.loads(result_path.read_text())
        mutation, probes = result["mutation"], result["probes"]
    else:
        m = work / ".mutation.json"
        mutation = json.loads(m.read_text()) if m.exists() else {"kind": "?"}
        outcome = _crash_outcome(work, status, timed_out)
        cli = work / ".cli.json"
        probes = json.loads(cli.read_text()) if cli.exists() else {}
        if probes and outcome["class"] in ("crash", "timeout") and not outcome.get("probe", "").startswith("cli") \
                and all(o["class"] in ("clean_error", "accepted_same") for o in probes.values()):
            outcome = {**outcome, "class": "contained", "inner": outcome["class"]}
        probes[outcome.get("probe", "?")] = outcome
    if any(o["class"] == "harness_error" for o in probes.values()):
        summary["harness_errors"] += 1
        summary.setdefault("harness_error_examples", [])
        if len(summary["harness_error_examples"]) < 5:
            summary["harness_error_examples"].append({"index": index, **next(iter(probes.values()))})
        shutil.rmtree(work, ignore_errors=True)
        return
    worst = min((o["class"] for o in probes.values()), key=SEVERITY.__getitem__)
    summary["classes"][worst] += 1
    by_kind = summary["by_kind"].setdefault(mutation["kind"], {})
    by_kind[worst] = by_kind.get(worst, 0) + 1
    new_groups = []
    for probe, outcome in probes.items():
        cls = outcome["class"]
        per = summary["by_probe"].setdefault(probe, {})
        per[cls] = per.get(cls, 0) + 1
        if cls not in BAD:
            continue
        sig = f"{probe}: {_signature(outcome)}"
        example = {"seed": seed, "index": index, "probe": probe, "mutation": mutation, **outcome}
        group = summary["groups"].get(sig)
        if group is None:
            group = summary["groups"][sig] = {"class": cls, "count": 0, "kinds": {}, "first": example}
            new_groups.append(group)
        group["count"] += 1
        group["kinds"][mutation["kind"]] = group["kinds"].get(mutation["kind"], 0) + 1
        if len(summary["examples"][cls]) < MAX_EXAMPLES:
            summary["examples"][cls].append(example)
    if keep or new_groups:  # the first mutant of each bad group (or every one with --keep) stays
        dest = (kept.parent / "mutants" / f"m{index}") if keep else kept / f"{worst}-{index}"
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(work, dest, ignore=shutil.ignore_patterns("replay"))
        for group in new_groups:
            group["kept"] = str(dest)
    shutil.rmtree(work, ignore_errors=True)


def table(summary: dict) -> str:
    """The one-screen report: classes per mutation kind, then the bad groups."""
    lines = [f"fuzz_readers: seed {summary['seed']}, {summary['inputs']} inputs, {summary['inputs_per_s']} inputs/s "
             f"({summary['jobs']} jobs, fuzz {summary['seconds']['fuzz']:.0f} s, setup {summary['seconds']['setup']:.0f} s)"]
    short = {"crash": "crash", "timeout": "tmout", "traceback": "trace", "wrong_success": "wrong", "contained": "contnd",
             "noisy_error": "noisy", "silent_change": "silent", "clean_error": "clean", "accepted_same": "same"}
    head = f"{'kind':<12}" + "".join(f"{short[c]:>8}" for c in CLASSES)
    lines += [head, "-" * len(head)]
    for kind in sorted(summary["by_kind"]):
        row = summary["by_kind"][kind]
        lines.append(f"{kind:<12}" + "".join(f"{row.get(c, 0):>8}" for c in CLASSES))
    lines.append(f"{'all':<12}" + "".join(f"{summary['classes'][c]:>8}" for c in CLASSES))
    if summary["harness_errors"]:
        lines.append(f"harness errors (mutants that could not be built): {summary['harness_errors']}")
    lines.append("")
    lines.append(f"bad outcomes by cause ({len(summary['groups'])} groups; probe: class | type | top frame | message):")
    for sig, g in list(summary["groups"].items())[:25]:
        f = g["first"]
        lines.append(f"{g['count']:>6}  {sig[:170]}")
        lines.append(f"        e.g. --seed {f['seed']} --only {f['index']}: {json.dumps(f['mutation'])[:150]}")
    if len(summary["groups"]) > 25:
        lines.append(f"   ... {len(summary['groups']) - 25} more groups in summary.json")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.fuzz_readers", description=__doc__.splitlines()[0])
    p.add_argument("--inputs", type=int, default=1000, help="number of mutants (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed: mutant i is a function of (seed, i)")
    p.add_argument("--out", type=Path, default=Path("out/fuzz"), help="folder for summary.json and examples")
    p.add_argument("--jobs", type=int, default=2, help="children at once (default 2)")
    p.add_argument("--replay-every", type=int, default=10, help="minwarp replay on every R-th input (0: never)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per input before it is killed")
    p.add_argument("--only", default=None, help="comma list of mutant indices to rerun")
    p.add_argument("--keep", action="store_true", help="keep every mutant's files under OUT/mutants")
    p.add_argument("--shot", default="garden", help="example shot to bake (default garden)")
    p.add_argument("--memory-mb", type=int, default=4096, help="address space a child may add (MiB, default 4096)")
    args = p.parse_args(argv)
    only = [int(v) for v in args.only.split(",")] if args.only else None
    summary = run(args.inputs, args.seed, args.out, args.jobs, args.replay_every, args.timeout, only, args.keep,
                  args.shot, args.memory_mb)
    print(table(summary))
    print(f"summary: {args.out / 'summary.json'}")
    return 0 if not any(summary["classes"][c] for c in BAD) else 1


if __name__ == "__main__":
    sys.exit(main())
