"""Every numba kernel of :mod:`gpu` once under bounds checking (issue 19 item 0: memory corruption).

numba does not check indices by default: an out-of-bounds write corrupts the heap silently and
the process dies later (``malloc(): unsorted double linked list corrupted``). This module runs
the CPU executor in every search mode and every numba competitor on small hand-made cases in a
child process with ``NUMBA_BOUNDSCHECK=1`` and a fresh ``NUMBA_CACHE_DIR`` (a kernel loaded from
the cache keeps the flags it was compiled with).

numba raises the boundscheck ``IndexError`` only outside ``prange`` bodies: inside a parallel
loop the exception is dropped (numba issues #4600, #9380) and the bad access goes ahead. The
child therefore replaces :data:`gpu.jit.njit` before any kernel module is imported, so that
every kernel is compiled serial (``parallel=False``: ``prange`` is ``range``), uncached and with
``boundscheck=True``. The kernels write disjoint outputs per loop iteration, so the serial form
makes exactly the accesses of the parallel one. The child first proves that the check is live
(a probe kernel that reads one past the end must raise), then reports every (case, executor)
as JSON, and which kernels were compiled, so that a kernel no case reaches fails the test.
The parent then replays the same cases with the ordinary (parallel, cached) kernels and asserts
the serial child's images bit for bit, so a parfor that lowers differently from its serial form
cannot hide behind the serial check.

The GL runtime is checked in the same cases by a fast test: every storage buffer is allocated
longer, with a sentinel tail that a store past the buffer's end would overwrite (Mesa llvmpipe
drops such stores silently, a GPU need not).

Cases (sizes in pixels, H x W): the executors' warm-up cases; a two-layer square over a
background at a size that is not a multiple of any tile (13 x 19); the environment and shadow
scenes of :mod:`tests.gpu_builders`; RGB aggregation weights; a tiled plan (tile 8) on 21 x 37
with skipped, static and updating clusters (border tiles cut by the image edge); a search
radius larger than the image (p = 16 px on 9 x 11, direct and occlusion search: the Vehicle
shot's direct competitor searched 15.9 px on 64 x 64); motion that leaves the image (+-200 px);
strong magnification (a 6x zoom: m clamped at M_MAX); one-row, one-column and 2 x 2 images.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: modules whose numba kernels the child must compile (gpu.jit.KERNEL_MODULES, as module names)
KERNEL_MODULES = ("gpu.cpu", "gpu.competitors.forward", "gpu.competitors.grid", "gpu.competitors.quadtree",
                  "gpu.competitors.optimum")


# --- the child -----------------------------------------------------------------------------------


def _serial_checked_njit():
    """Make :data:`gpu.jit.njit` compile serial, uncached, bounds-checked kernels (module docstring)."""
    import numba

    import gpu.jit

    def njit(*args, **options):
        options.update(cache=False, parallel=False, boundscheck=True)
        return numba.njit(*args, **options)

    gpu.jit.njit = njit
    return njit


def _cases():
    """[(name, ldi, flow, plan)] of the module docstring; each plan's ``b * p`` bounds its motion."""
    import dataclasses

    import numpy as np

    from flowschema.domain import SampleDomain
    from gpu import executor as ex
    from tests import gpu_builders as gb

    out = []
    for lit, size in ((True, 4), (False, 8)):
        out.append((f"warmup_{size}{'_lit' if lit else ''}", *ex.warmup_case(size, lit=lit)))

    # two layers, 13 x 19 (no tile divides it), the square moving right and down, 1 px per 1/8
    ldi, inside, _, _ = gb.square_scene(13, 19, box=(3, 9, 4, 12), seed=1)
    off = np.zeros((2, 13, 19, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 8.0, 0.0)
    off[0, ..., 1] = np.where(inside, -5.0, 0.0)
    flow = gb.linear_flow(gb.TIME, ldi.depth, [off])
    plan = dataclasses.replace(gb.chain_plan(gb.TIME, np.arange(6) / 8.0), b=np.array([8.0]))
    out.append(("square_13x19", ldi, flow, plan))

    ldi, flow, plan, _, _ = gb.environment_scene()
    out.append(("environment_12x40", ldi, flow, dataclasses.replace(plan, b=np.array([8.0]))))
    ldi, flow, plan = gb.shadow_slide_scene()
    out.append(("shadow_8x32", ldi, flow, dataclasses.replace(plan, b=np.array([8.0]))))
    ldi, flow, plan, _ = gb.rgb_weight_scene()
    out.append(("rgb_weights_16x24", ldi, flow, dataclasses.replace(plan, b=np.array([8.0]))))

    # tile 8 on 21 x 37: 3 x 5 tiles, the last row and column cut by the image edge
    ldi, inside, _, _ = gb.square_scene(21, 37, box=(5, 17, 9, 30), seed=2)
    off = np.zeros((2, 21, 37, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 16.0, 0.0)
    flow = gb.linear_flow(gb.TIME, ldi.depth, [off])
    clusters = np.array([[0, 0, -1, 1, 2], [0, 0, -1, 1, 2], [2, 2, 2, 1, 0]])
    n = 7
    updates = np.zeros((n, 3), np.uint8)
    updates[:, 0] = 1
    updates[::2, 2] = 1
    plan = gb.chain_plan(gb.TIME, np.arange(n) / 8.0, tile_size=8, clusters=clusters, updates=updates, p=2.0)
    out.append(("tiled_21x37", ldi, flow, dataclasses.replace(plan, b=np.array([8.0]))))

    # the search radius exceeds the image: 16 px motion per unit over a 9 x 11 image, p = 16
    ldi, inside, _, _ = gb.square_scene(9, 11, box=(2, 6, 3, 8), seed=3)
    off = np.zeros((2, 9, 11, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 16.0, 0.0)
    off[0, ..., 1] = np.where(inside, 12.0, 0.0)
    off[1, ..., 0] = -16.0
    lens = SampleDomain(("lens_u", "lens_v"))
    flow = gb.linear_flow(lens, ldi.depth, [off, np.roll(off, 1, axis=-1)])
    samples = [[0.0, 0.0], [1.0, 0.0], [-1.0, 0.5], [0.0, -1.0], [0.7, 0.7]]
    plan = dataclasses.replace(gb.make_plan(lens, samples, [-1, 0, 0, 2, 0], p=16.0), b=np.array([1.0, 1.0]))
    out.append(("radius16_9x11", ldi, flow, plan))

    # motion far out of the image, both ways
    ldi, inside, _, _ = gb.square_scene(10, 14, box=(2, 7, 3, 9), seed=4)
    off = np.zeros((2, 10, 14, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 200.0, -200.0)
    off[0, ..., 1] = np.where(inside, -200.0, 200.0)
    off[1, ..., 0] = 200.0
    flow = gb.linear_flow(gb.TIME, ldi.depth, [off])
    plan = gb.make_plan(gb.TIME, [0.0, 1.0, -1.0, 0.02], [-1, 0, 0, 0], p=3.0)
    out.append(("offscreen_10x14", ldi, flow, dataclasses.replace(plan, b=np.array([1.0]))))

    # a 6x zoom about the image centre: magnification clamped, sub-pixel fetch at the border
    h, w = 12, 12
    rng = np.random.default_rng(5)
    depth = np.full((1, h, w), 4.0, np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    zoom = np.zeros((1, h, w, 3), np.float32)
    zoom[0, ..., 0] = 5.0 * (xx + 0.5 - w / 2)
    zoom[0, ..., 1] = 5.0 * (yy + 0.5 - h / 2)
    flow = gb.linear_flow(gb.TIME, depth, [zoom])
    plan = gb.chain_plan(gb.TIME, [0.0, 0.5, 1.0], p=4.0)
    ldi = gb.make_ldi(rng.random((1, h, w, 3)), depth)
    out.append(("zoom_12x12", ldi, flow, dataclasses.replace(plan, b=np.array([30.0]))))

    for h, w in ((1, 9), (9, 1), (2, 2)):
        depth = np.full((1, h, w), 5.0, np.float32)
        off = np.zeros((1, h, w, 3), np.float32)
        off[..., 0] = 8.0
        off[..., 1] = -8.0
        flow = gb.linear_flow(gb.TIME, depth, [off])
        plan = gb.chain_plan(gb.TIME, np.arange(4) / 8.0)
        ldi = gb.make_ldi(np.random.default_rng(h * w).random((1, h, w, 3)), depth)
        out.append((f"thin_{h}x{w}", ldi, flow, dataclasses.replace(plan, b=np.array([8.0]))))
    return out


class _ReferenceGather:
    """The per-pixel gather kernels of :mod:`gpu.cpu` (``_jacobian``, ``_search`` with
    ``_refine``), which the tile pass of :mod:`gpu.warp` replaced on the replay path and which
    stay as the reference its NNFs are tested against (tests/gpu/test_warp.py): one step from
    the root (identity NNF) to the plan's sample 1, in the occlusion-aware and the direct mode.
    "Images" are the NNFs (as float32: finite by construction)."""

    def replay(self, ldi, flow, plan):
        import numpy as np

        from gpu import cpu
        from gpu import executor as ex

        n_f, h, w = flow.valid.shape
        n = h * w
        f = np.ascontiguousarray(flow.evaluate(plan.samples[min(1, plan.n_samples - 1)], np.float32).reshape(n_f, n, 3))
        valid = np.ascontiguousarray(flow.valid.reshape(n_f, n))
        jac, cand = np.empty((n_f, n, 4), np.float32), np.empty((n_f, n, 4), np.float32)
        cpu._jacobian(f, valid, jac, cand, h, w, ex.JACOBIAN_JUMP, ex.M_MIN, ex.M_MAX)
        parent = np.where(valid, np.arange(n, dtype=np.int32)[None, :], -1).astype(np.int32)
        parent_depth = np.ascontiguousarray(flow.root[..., 2].reshape(n_f, n), np.float32)
        tile = 16
        active = np.ones((-(-h // tile), -(-w // tile)), np.uint8)
        out = {}
        for mode in ("occlusion", "direct"):
            nnf, depth = np.empty((n_f, n), np.int32), np.empty((n_f, n), np.float32)
            cpu._search(cand, parent, parent_depth, nnf, depth, active, h, w, tile, ex.search_radius(plan.p),
                        ex.SEARCH_MODES.index(mode), ex.DISTANCE_WEIGHT)
            out[f"nnf_{mode}"] = nnf.astype(np.float32)
        return out


def _executors():
    """[(name, executor)]: the CPU executor in every search mode (and with its options off),
    every numba competitor (point, grid, quad-tree at two root sizes, direct in both searches,
    optimum), and the reference gather kernels of gpu.cpu (:class:`_ReferenceGather`)."""
    from gpu.competitors.direct import DirectSearch
    from gpu.competitors.grid import GridWarp
    from gpu.competitors.optimum import OptimumPass
    from gpu.competitors.quadtree import QuadtreeWarp
    from gpu.competitors.splat import PointSplat
    from gpu.cpu import CpuExecutor
    from gpu.executor import SEARCH_MODES

    out = [(f"cpu_{m}", CpuExecutor(search=m)) for m in SEARCH_MODES]
    out.append(("cpu_plain", CpuExecutor(sort_layers=False, subpixel=False, skip_tiles=False)))
    out += [("point", PointSplat()), ("grid", GridWarp()), ("quadtree", QuadtreeWarp()),
            ("quadtree_4", QuadtreeWarp(root_size=4)), ("direct", DirectSearch()),
            ("direct_alg1", DirectSearch(search="direct")), ("optimum", OptimumPass()),
            ("reference_gather", _ReferenceGather())]
    return out


def child_main(images_path: str) -> None:
    """Run in the child (see the module docstring); prints one JSON object on the last line and
    saves every output image to ``images_path`` (npz, keys ``case|executor|output``)."""
    import importlib
    import traceback

    import numba
    import numpy as np
    from numba.core import config

    njit = _serial_checked_njit()
    report = {"boundscheck_env": bool(config.BOUNDSCHECK), "probe": None, "results": [], "uncompiled": []}

    @njit
    def probe(a):
        return a[a.shape[0]]

    try:
        probe(np.zeros(3))
        report["probe"] = "no error"
    except IndexError as err:
        report["probe"] = f"IndexError: {err}"

    modules = [importlib.import_module(m) for m in KERNEL_MODULES]
    saved = {}
    for case, ldi, flow, plan in _cases():
        for name, executor in _executors():
            try:
                images = executor.replay(ldi, flow, plan)
                saved.update({f"{case}|{name}|{out}": img for out, img in images.items()})
                finite = all(bool(np.all(np.isfinite(img))) for img in images.values())
                report["results"].append({"case": case, "executor": name, "ok": True, "finite": finite})
            except Exception as err:  # noqa: BLE001 - reported to the parent, which fails the test
                report["results"].append({"case": case, "executor": name, "ok": False, "error": repr(err),
                                          "traceback": traceback.format_exc(limit=8)})
    for mod in modules:
        for attr, obj in vars(mod).items():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                if not obj.signatures and obj.targetoptions.get("inline", "never") != "always":
                    report["uncompiled"].append(f"{mod.__name__}.{attr}")
    np.savez(images_path, **saved)
    print(json.dumps(report))


# --- the test ------------------------------------------------------------------------------------


@pytest.mark.slow
def test_every_kernel_stays_in_bounds(tmp_path):
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"),
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    images = tmp_path / "serial.npz"
    proc = subprocess.run([sys.executable, __file__, str(images)], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=1200)
    assert proc.returncode == 0, f"child died ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["boundscheck_env"]
    assert report["probe"].startswith("IndexError"), report["probe"]  # the check is live in the child
    failed = [r for r in report["results"] if not r["ok"]]
    assert not failed, "\n".join(f"{r['case']} / {r['executor']}: {r['error']}\n{r['traceback']}" for r in failed)
    n_cases, n_executors = len({r["case"] for r in report["results"]}), len({r["executor"] for r in report["results"]})
    assert len(report["results"]) == n_cases * n_executors and n_cases >= 13 and n_executors >= 11
    assert not report["uncompiled"], f"kernels no case reached: {report['uncompiled']}"
    assert all(r["finite"] for r in report["results"])
    # the parallel kernels of this process (the ones users run) give the serial kernels' images
    # bit for bit: a parfor that lowered differently from its serial form would show here
    import numpy as np

    serial = np.load(images)
    executors = dict(_executors())
    for case, ldi, flow, plan in _cases():
        for name, executor in executors.items():
            for out, img in executor.replay(ldi, flow, plan).items():
                assert np.array_equal(img, serial[f"{case}|{name}|{out}"], equal_nan=True), f"{case} / {name} / {out}"


# --- GL: dispatch sizes against buffer sizes -----------------------------------------------------

#: bytes of sentinel after the end of every storage buffer of the guarded GL replay
GUARD_BYTES = 4096
GUARD_WORD = 0x7E57AB1E


@pytest.fixture
def guarded_buffers(monkeypatch):
    """Every storage buffer of :class:`gpu.runtime.GlExecutor` allocated GUARD_BYTES longer, the
    tail filled with GUARD_WORD and checked when the replay releases its buffers.

    Mesa llvmpipe drops stores past the end of a bound buffer (a GPU need not), so a shader that
    over-dispatches would go unseen there; inside the longer buffer it lands in the tail, which
    this fixture reads back. Yields the list of ``(what, nbytes, first bad byte)`` found."""
    import numpy as np

    from gpu import runtime

    bad: list = []
    sizes: dict = {}
    make, release = runtime._Buffers.make, runtime._Buffers.release
    tail = np.full(GUARD_BYTES // 4, GUARD_WORD, np.uint32).tobytes()

    def guarded_make(self, data=None, reserve: int = 0, what: str = "buffer"):
        size = data.nbytes if data is not None else max(int(reserve), 4)
        buf = make(self, reserve=size + GUARD_BYTES, what=what) if data is None else make(
            self, np.frombuffer(np.ascontiguousarray(data).tobytes() + tail, np.uint8), what=what)
        if data is None:
            buf.write(tail, offset=size)
        sizes[id(buf)] = (what, size)
        return buf

    def checked_release(self):
        for buf in self.items:
            what, size = sizes.pop(id(buf))
            got = buf.read(size=GUARD_BYTES, offset=size)
            if got != tail:
                first = next(k for k in range(GUARD_BYTES) if got[k] != tail[k])
                bad.append((what, size, first))
        release(self)

    monkeypatch.setattr(runtime, "MAX_BUFFER_BYTES", runtime.MAX_BUFFER_BYTES + GUARD_BYTES)
    monkeypatch.setattr(runtime._Buffers, "make", guarded_make)
    monkeypatch.setattr(runtime._Buffers, "release", checked_release)
    yield bad


@pytest.mark.parametrize("search", ("occlusion", "direct", "splat"))
def test_gl_runtime_writes_stay_inside_its_buffers(gl_ctx, guarded_buffers, search):
    """The GL runtime on the bounds-check cases (odd sizes, border tiles, a search radius over the
    image, off-screen motion, thin images): no store past any storage buffer, and the images of
    the CPU executor (tolerance of tests/gpu/test_gl_runtime.py)."""
    import numpy as np

    from gpu.cpu import CpuExecutor
    from gpu.runtime import GlExecutor

    gl = GlExecutor(ctx=gl_ctx, search=search)
    try:
        for case, ldi, flow, plan in _cases():
            out_gl = gl.replay(ldi, flow, plan)
            out_cpu = CpuExecutor(search=search).replay(ldi, flow, plan)
            assert not guarded_buffers, f"{case}: stores past the end of {guarded_buffers}"
            for name in out_cpu:
                assert np.allclose(out_gl[name], out_cpu[name], atol=2e-6, rtol=0), f"{case} / {name}"
    finally:
        gl.release()


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    child_main(sys.argv[1])
