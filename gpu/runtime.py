"""The GL executor: replays a minimal-warp plan with OpenGL 4.3 compute shaders (paper §5.3, §5.4).

The same semantics as the CPU executor (:mod:`gpu.cpu`, conventions in :mod:`gpu.executor`), pass
for pass, on flat std430 storage buffers indexed like the CPU's ``(layer, row * W + column)``
arrays (GLSL in ``gpu/shaders``, loaded through :func:`gpu.shaders.source`):

1. ``request.glsl``: ``root + sum_k c_k(s) weights_k`` per flow layer, float32 in pilot order;
   ``c(s)`` is computed on the CPU in float64 (:meth:`flowschema.flow.CardinalBasis.coefficients`)
   and uploaded per sample as K float32 numbers. The pilot offsets of a layer are stored in
   pilot chunks of at most :data:`MAX_BUFFER_BYTES` (llvmpipe caps one storage buffer at
   128 MiB); one dispatch per (layer, chunk), the float32 partial sum kept between chunks, so
   the sum is the CPU's bit for bit.
2. ``magnification.glsl``: Jacobian and magnification (double precision, as the CPU).
3. ``search.glsl`` on the tiles whose cluster updates at the step (the list uploaded per step),
   ``copy_tiles.glsl`` on the others: every step writes a complete NNF set from its parent's, so
   a reused buffer never shows stale tiles (the ping-pong pitfall of issue 5).
   ``copy_tiles.glsl`` also copies the parent's shaded image and picks there (``IMAGE``): a
   tile that does not update shows the image it showed at the parent, as on the CPU
   (:mod:`gpu.warp`).
4. ``shade.glsl`` on the updating tiles: layer pick, sub-pixel fetch, shadow layers (double
   precision), into the set's image buffer.
5. ``aggregate.glsl``: ``A[i, o] * rgb``, ``A[i, o] * coverage`` and ``A[i, o]`` accumulated
   in the shader into two RGBA32F images per output (no global blending); renormalised on readback by
   :func:`gpu.executor.finalize`. The accumulators are float32 (the CPU's are float64).

The traversal stack lives on the GPU: one set (int32 NNF and float32 depth of all flow layers,
the shaded RGBA and the layer picks) per stack entry still to be warped from, plus the root's, recycled as
:func:`gpu.executor.traversal` releases them (at most ``plan.max_stack_depth + 1`` alive).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import Plan
from gpu import executor as ex
from gpu import shaders
from usd_plugin.errors import MinwarpError

SEARCH_MODES = ex.SEARCH_MODES
#: the largest storage buffer the runtime allocates (llvmpipe's cap on one SSBO)
MAX_BUFFER_BYTES = 128 * 1024 * 1024
#: the largest pilot-offset chunk of one flow layer (a buffer of its own; tests lower it)
WEIGHT_CHUNK_BYTES = MAX_BUFFER_BYTES
#: work groups per dispatch dimension (GL's guaranteed minimum; tests lower it)
MAX_GROUPS = 65535
#: work-group size of the 1-D passes
LOCAL = 64


def _tile_grid(plan: Plan, h: int, w: int) -> tuple[np.ndarray, int]:
    got = ex.tile_grid(plan, h, w)
    if isinstance(got, tuple):
        return got
    clusters = np.asarray(plan.tile_clusters)  # older gpu.executor: tile size apart
    if not plan.tile_size or clusters.size == 0:
        t = max(h, w)
        return np.zeros((1, 1), np.int32), t
    return got, int(plan.tile_size)


class _Buffers:
    """Storage buffers of one replay; released together."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.items = []

    def make(self, data=None, reserve: int = 0, what: str = "buffer"):
        size = data.nbytes if data is not None else reserve
        if size > MAX_BUFFER_BYTES:
            raise MinwarpError(
                f"GL runtime: the {what} needs {size / 2**20:.0f} MiB, over the {MAX_BUFFER_BYTES // 2**20} MiB "
                "a storage buffer may hold; replay at a lower resolution or with the CPU executor"
            )
        buf = self.ctx.buffer(np.ascontiguousarray(data).tobytes() if data is not None else None,
                              reserve=max(int(size), 4) if data is None else 0)
        self.items.append(buf)
        return buf

    def release(self):
        for b in self.items:
            b.release()
        self.items.clear()


class GlExecutor:
    """Replays plans with OpenGL compute shaders. Options as :class:`gpu.cpu.CpuExecutor`
    (``search``, ``sort_layers``, ``subpixel``, ``skip_tiles``, ``on_sample``, ``premultiplied``),
    plus ``tolerance`` (the stop rule of nested levels, :class:`gpu.executor.StopRule`; None:
    the plan's) and ``ctx``: a moderngl context (default: :func:`gpu.context.create_context`, created on
    first use and kept). ``on_sample(state)`` receives a :class:`gpu.cpu.SampleState` read back
    from the GPU after every step (slow; for tests and tools); ``on_step(done)`` the number of
    steps done, read back nothing (progress); ``on_accumulators(acc)`` the un-normalised sums
    (:class:`gpu.executor.Accumulators`, float32 widened) once at the end."""

    name = "gl"

    def __init__(self, ctx=None, search: str = "occlusion", sort_layers: bool = True, subpixel: bool = True,
                 skip_tiles: bool = True, on_sample: Callable | None = None, premultiplied: bool = False,
                 tolerance: float | None = None, on_step: Callable[[int], None] | None = None,
                 on_accumulators: Callable[[ex.Accumulators], None] | None = None):
        if search not in SEARCH_MODES:
            raise ValueError(f"search must be one of {SEARCH_MODES}, got {search!r}")
        self._ctx = ctx
        self._owns_ctx = ctx is None
        self.search = search
        self.sort_layers = sort_layers
        self.subpixel = subpixel
        self.skip_tiles = skip_tiles
        self.on_sample = on_sample
        self.on_step = on_step
        self.premultiplied = premultiplied
        self.tolerance = tolerance
        self.on_accumulators = on_accumulators
        self._programs: dict = {}

    @property
    def ctx(self):
        if self._ctx is None:
            from gpu.context import create_context

            self._ctx = create_context()
        return self._ctx

    def renderer(self) -> str:
        from gpu.context import renderer

        return renderer(self.ctx)

    def program(self, name: str, **defines):
        """The compiled compute shader ``name`` with ``defines`` (cached per executor)."""
        key = (name, tuple(sorted(defines.items())))
        prog = self._programs.get(key)
        if prog is None:
            text = shaders.source(name, {"LOCAL": LOCAL, **defines})
            try:
                prog = self.ctx.compute_shader(text)
            except Exception as err:  # noqa: BLE001 - moderngl.Error
                raise MinwarpError(f"GL runtime: shader {name} does not compile on {self.renderer()}: {err}") from None
            self._programs[key] = prog
        return prog

    # -- replay -----------------------------------------------------------------------------------

    def replay(self, ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0,
               stats: dict | None = None) -> dict[str, np.ndarray]:
        t_start = time.perf_counter()
        ex.check_plan(plan, flow)
        scene = ex.prepare(ldi, flow, sort=self.sort_layers)
        n_steps = ex.n_progressive_steps(plan.n_samples, progressive)
        ctx = self.ctx
        bufs = _Buffers(ctx)
        textures = []
        try:
            run = _Replay(self, ctx, bufs, textures, ldi, flow, plan, scene, n_steps, stats is not None)
            images, info = run.execute()
        finally:
            bufs.release()
            for t in textures:
                t.release()
        err = ctx.error
        if err != "GL_NO_ERROR":
            raise MinwarpError(f"GL runtime: OpenGL error {err} during the replay on {self.renderer()}")
        if stats is not None:
            info["seconds"] = time.perf_counter() - t_start
            info["renderer"] = self.renderer()
            stats.update(info)
        return {spec.name: images[o] for o, spec in enumerate(plan.outputs)}

    def release(self) -> None:
        """Release the compiled programs (and the context if this executor created it)."""
        for p in self._programs.values():
            p.release()
        self._programs.clear()
        if self._owns_ctx and self._ctx is not None:
            self._ctx.release()
            self._ctx = None


class _Replay:
    """One replay's GPU state and passes (see the module docstring)."""

    def __init__(self, owner: GlExecutor, ctx, bufs: _Buffers, textures: list, ldi, flow, plan, scene,
                 n_steps: int, timed: bool):
        self.o, self.ctx, self.bufs, self.textures = owner, ctx, bufs, textures
        self.ldi, self.flow, self.plan, self.scene = ldi, flow, plan, scene
        self.n_steps, self.timed = n_steps, timed
        h, w = scene.height, scene.width
        self.h, self.w, self.n = h, w, h * w
        self.n_f = scene.n_flow_layers
        clusters, self.tile = _tile_grid(plan, h, w)
        if not owner.skip_tiles:
            clusters = np.zeros_like(clusters)
        self.clusters = clusters
        self.radii = ex.step_radii(plan, n_steps)  # per step: its level's p
        self.radius = int(self.radii[0])
        self.stop = ex.make_stop_rule(plan, owner.tolerance, clusters.shape, self.tile, h, w, ldi.guard_band)
        self.ends = ex.level_ends(plan, n_steps) if self.stop is not None else {}
        self.coeffs = (flow.basis().coefficients(plan.samples[:n_steps]) if flow.n_pilots
                       else np.zeros((n_steps, 0)))
        self._compile()
        self._upload()

    def _compile(self):
        sc = self.scene
        common = {"KAPPA_D": float(ex.DISTANCE_WEIGHT)}
        self.p_request = self.o.program("request.glsl")
        self.p_mag = self.o.program("magnification.glsl", JUMP_D=float(ex.JACOBIAN_JUMP), M_MIN_D=float(ex.M_MIN),
                                    M_MAX_D=float(ex.M_MAX), **common)
        if self.o.search == "splat":
            self.p_splat = self.o.program("splat.glsl")
        else:
            self.p_search = self.o.program("search.glsl", MODE=SEARCH_MODES.index(self.o.search), **common)
        self.p_copy = self.o.program("copy_tiles.glsl", IMAGE=False)
        self.p_copy_image = self.o.program("copy_tiles.glsl", IMAGE=True)
        self.p_shade = self.o.program(
            "shade.glsl", N_SURFACE=sc.n_layers, N_LIGHTS=max(sc.n_lights, 1), N_LIGHTS_USED=sc.n_lights,
            LIT=bool(sc.lit), SUBPIXEL=bool(self.o.subpixel), ZTOL_D=float(ex.SUBPIXEL_DEPTH_TOLERANCE),
            INV_PI_D=1.0 / math.pi, **common)
        self.p_agg = self.o.program("aggregate.glsl")

    def _upload(self):
        sc, n, n_f, mk = self.scene, self.n, self.n_f, self.bufs.make
        self.b_root = mk(sc.root.reshape(n_f, n, 3), what="root flow")
        self.b_valid = mk(sc.valid.reshape(n_f, n).astype(np.int32), what="validity")
        n_k = sc.weights.shape[3]
        per_pilot = n * 3 * 4
        chunk = max(1, min(WEIGHT_CHUNK_BYTES, MAX_BUFFER_BYTES) // per_pilot)
        self.w_chunks = []  # per flow layer: [(k0, nk, buffer)]
        for f in range(n_f):
            wf = sc.weights[f].reshape(n, n_k, 3).transpose(1, 2, 0)  # (K, 3, N): pilot-major
            self.w_chunks.append([(k0, min(chunk, n_k - k0),
                                   mk(np.ascontiguousarray(wf[k0:k0 + chunk], np.float32), what="pilot offsets"))
                                  for k0 in range(0, n_k, chunk)])
        self.n_chunks = max((len(c) for c in self.w_chunks), default=0)
        self.b_coeff = mk(reserve=4 * max(n_k, 1), what="coefficients")
        self.n_k = n_k
        self.b_cand = mk(reserve=n_f * n * 16, what="flow and magnification")
        self.b_jac = mk(reserve=n_f * n * 16, what="Jacobian")
        n_l = sc.n_layers
        surf = np.zeros((n_l, n, 2, 4), np.float32)
        surf[:, :, 0, :3] = sc.color.reshape(n_l, n, 3)
        surf[:, :, 0, 3] = sc.depth.reshape(n_l, n)
        surf[:, :, 1, :3] = sc.albedo.reshape(n_l, n, 3)
        surf[:, :, 1, 3] = sc.alpha.reshape(n_l, n)  # sub-pixel coverage, 0 empty
        self.b_surf = mk(surf, what="LDI layers")
        n_li = sc.n_lights
        light = np.zeros((n_l, n, max(n_li, 1), 4), np.float32)
        if n_li:
            light[..., :3] = sc.irradiance.reshape(n_l, n, n_li, 3)
            light[..., 3] = sc.visibility.reshape(n_l, n, n_li)
        self.b_light = mk(light, what="LDI light layers")
        self.n_lights_arr = max(n_li, 1)
        self.shadow_bytes = np.ascontiguousarray(sc.shadow_index, np.int32).tobytes() or np.zeros(1, np.int32).tobytes()
        self.b_params = mk(reserve=8 * self.n_lights_arr + len(self.shadow_bytes), what="shading parameters")
        self.b_escapes = mk(sc.escapes.reshape(n).astype(np.int32), what="environment mask")
        self.b_tiles = mk(reserve=4 * self.clusters.size, what="tile list")
        root_nnf = sc.identity_nnf.reshape(n_f, n)
        root_depth = np.where(sc.valid, sc.root[..., 2], np.float32(np.inf)).astype(np.float32).reshape(n_f, n)
        self.root_set = (mk(root_nnf, what="NNF"), mk(root_depth, what="NNF depth"),
                         mk(reserve=n * 16, what="shaded image"), mk(reserve=n * 8, what="layer picks"))
        n_o = self.plan.n_outputs
        zeros = np.zeros((self.h, self.w, 4), np.float32).tobytes()
        self.acc = []
        for _ in range(n_o):
            pair = []
            for _ in range(2):
                t = self.ctx.texture((self.w, self.h), 4, zeros, dtype="f4")
                t.filter = (0x2600, 0x2600)  # NEAREST (never sampled; images only)
                self.textures.append(t)
                pair.append(t)
            self.acc.append(tuple(pair))

    def _new_set(self):
        nbytes, mk = self.n_f * self.n * 4, self.bufs.make
        return (mk(reserve=nbytes, what="NNF"), mk(reserve=nbytes, what="NNF depth"),
                mk(reserve=self.n * 16, what="shaded image"), mk(reserve=self.n * 8, what="layer picks"))

    # -- passes -----------------------------------------------------------------------------------

    @staticmethod
    def _grid(count: int, local: int = LOCAL) -> tuple[int, int]:
        """(x, y) work groups covering ``count`` invocations (dispatch.glsl numbering)."""
        g = max(1, -(-count // local))
        gx = min(g, MAX_GROUPS)
        return gx, -(-g // gx)

    def request(self, i: int):
        p, n = self.p_request, self.n
        self.b_root.bind_to_storage_buffer(0)
        self.b_valid.bind_to_storage_buffer(2)
        self.b_cand.bind_to_storage_buffer(3)
        self.b_coeff.bind_to_storage_buffer(4)
        if i > 0 and self.n_k:
            self.b_coeff.write(self.coeffs[i].astype(np.float32).tobytes())
        p["u_n"].value = n
        for f in range(self.n_f):
            p["u_layer"].value = f
            chunks = self.w_chunks[f] if (i > 0 and self.n_k) else []
            if not chunks:
                p["u_root_only"].value, p["u_first"].value, p["u_k0"].value, p["u_nk"].value = 1, 1, 0, 0
                self.b_root.bind_to_storage_buffer(1)  # unused
                p.run(*self._grid(n))
                continue
            for c, (k0, nk, buf) in enumerate(chunks):
                buf.bind_to_storage_buffer(1)
                p["u_root_only"].value, p["u_first"].value, p["u_k0"].value, p["u_nk"].value = 0, int(c == 0), k0, nk
                p.run(*self._grid(n))
                self.ctx.memory_barrier()
        self.ctx.memory_barrier()
        m = self.p_mag
        self.b_valid.bind_to_storage_buffer(2)
        self.b_cand.bind_to_storage_buffer(3)
        self.b_jac.bind_to_storage_buffer(5)
        m["u_w"].value, m["u_h"].value = self.w, self.h
        m.run(*self._grid(n), self.n_f)
        self.ctx.memory_barrier()

    def splat(self, out_set):
        """Search mode ``splat``: the forward z-splat of splat.glsl into ``out_set``, all tiles."""
        p = self.p_splat
        out_set[0].bind_to_storage_buffer(2)
        out_set[1].bind_to_storage_buffer(3)
        self.b_cand.bind_to_storage_buffer(4)
        p["u_w"].value, p["u_h"].value = self.w, self.h
        for stage in range(4):
            p["u_pass"].value = stage
            p.run(*self._grid(self.n), self.n_f)
            self.ctx.memory_barrier()

    def search(self, parent_set, out_set, active: np.ndarray):
        if self.o.search == "splat":
            self.splat(out_set)
            return
        flat = active.reshape(-1).astype(bool)
        on = np.nonzero(flat)[0]
        off = np.nonzero(~flat)[0]
        self.b_tiles.write(np.concatenate([on, off]).astype(np.int32).tobytes())
        blocks = -(-self.tile * self.tile // LOCAL)
        n_tx = active.shape[1]
        parent_set[0].bind_to_storage_buffer(0)
        parent_set[1].bind_to_storage_buffer(1)
        out_set[0].bind_to_storage_buffer(2)
        out_set[1].bind_to_storage_buffer(3)
        self.b_cand.bind_to_storage_buffer(4)
        self.b_tiles.bind_to_storage_buffer(5)
        for prog, count, offset, layers in ((self.p_search, on.size, 0, self.n_f), (self.p_copy, off.size, on.size, self.n_f),
                                            (self.p_copy_image, off.size, on.size, 1)):
            if count == 0:
                continue
            if prog is self.p_copy_image:  # the tiles that do not update show the parent's image
                parent_set[2].bind_to_storage_buffer(0)
                parent_set[3].bind_to_storage_buffer(1)
                out_set[2].bind_to_storage_buffer(2)
                out_set[3].bind_to_storage_buffer(3)
            self._tile_uniforms(prog, n_tx, offset, count, blocks)
            if prog is self.p_search:
                prog["u_radius"].value = self.radius
            prog.run(*self._grid(count * blocks, 1), layers)
        self.ctx.memory_barrier()
        return on

    def _tile_uniforms(self, prog, n_tx: int, offset: int, count: int, blocks: int) -> None:
        prog["u_w"].value, prog["u_h"].value, prog["u_tile"].value = self.w, self.h, self.tile
        prog["u_n_tx"].value, prog["u_tile_offset"].value, prog["u_blocks"].value = n_tx, int(offset), blocks
        prog["u_count"].value = int(count)

    def shade(self, nnf_set, light_w: np.ndarray, active: np.ndarray):
        """Pick and shade the tiles that update (``active``; the others copied their parent's
        image in :meth:`search`) into the set's image and pick buffers."""
        on = np.nonzero(active.reshape(-1).astype(bool))[0]
        if on.size == 0:
            return
        self.b_tiles.write(on.astype(np.int32).tobytes())
        lw = np.zeros(self.n_lights_arr, np.float64)
        lw[: light_w.size] = light_w
        self.b_params.write(lw.tobytes() + self.shadow_bytes)
        self.b_cand.bind_to_storage_buffer(0)
        self.b_jac.bind_to_storage_buffer(1)
        nnf_set[0].bind_to_storage_buffer(2)
        self.b_surf.bind_to_storage_buffer(3)
        self.b_light.bind_to_storage_buffer(4)
        self.b_params.bind_to_storage_buffer(9)
        nnf_set[2].bind_to_storage_buffer(6)
        nnf_set[3].bind_to_storage_buffer(7)
        self.b_escapes.bind_to_storage_buffer(8)
        self.b_tiles.bind_to_storage_buffer(5)
        p = self.p_shade
        blocks = -(-self.tile * self.tile // LOCAL)
        self._tile_uniforms(p, active.shape[1], 0, on.size, blocks)
        p.run(*self._grid(on.size * blocks, 1))
        self.ctx.memory_barrier()

    def aggregate(self, nnf_set, outs: np.ndarray, vals: np.ndarray):
        p = self.p_agg
        nnf_set[2].bind_to_storage_buffer(6)
        p["u_w"].value, p["u_h"].value = self.w, self.h
        for o, a in zip(outs, vals):
            acc_rgb, acc_w = self.acc[int(o)]
            acc_rgb.bind_to_image(0, read=True, write=True)
            acc_w.bind_to_image(1, read=True, write=True)
            a3 = np.broadcast_to(np.asarray(a, np.float64), (3,)) if np.size(a) == 1 else np.asarray(a)
            p["u_a"].value = tuple(float(v) for v in a3)
            p.run(-(-self.w // 8), -(-self.h // 8))
            self.ctx.memory_barrier()

    # -- readback ---------------------------------------------------------------------------------

    def read_state(self, i: int, parent: int, nnf_set, active):
        from gpu.cpu import SampleState

        n_f, h, w = self.n_f, self.h, self.w
        cand = np.frombuffer(self.b_cand.read(), np.float32).reshape(n_f, h, w, 4)
        rgba = np.frombuffer(nnf_set[2].read(), np.float32).reshape(h, w, 4)
        pick = np.frombuffer(nnf_set[3].read(), np.int32).reshape(h, w, 2)
        return SampleState(
            index=i, parent=parent, sample=self.plan.samples[i],
            nnf=np.frombuffer(nnf_set[0].read(), np.int32).reshape(n_f, h, w).copy(),
            depth=np.frombuffer(nnf_set[1].read(), np.float32).reshape(n_f, h, w).copy(),
            flow=np.ascontiguousarray(cand[..., :3]), magnification=np.ascontiguousarray(cand[..., 3]),
            pick_layer=pick[..., 0].copy(), pick_src=pick[..., 1].copy(),
            rgb=np.ascontiguousarray(rgba[..., :3]), defined=rgba[..., 3] != 0, active=active.copy(),
            scene=self.scene, covered=np.maximum(rgba[..., 3] - 1.0, 0.0),
        )

    def read_accumulators(self):
        """(acc_rgb (n_o, H, W, 3), acc_w (n_o, H, W, C), acc_cov (n_o, H, W)) float64 from the
        float32 accumulator images."""
        n_o = self.plan.n_outputs
        n_c = 3 if np.ndim(self.plan.aggregation[2]) == 2 else 1
        acc_rgb = np.zeros((n_o, self.h, self.w, 3), np.float64)
        acc_w = np.zeros((n_o, self.h, self.w, n_c), np.float64)
        acc_cov = np.zeros((n_o, self.h, self.w), np.float64)
        for o, (t_rgb, t_w) in enumerate(self.acc):
            rgbc = np.frombuffer(t_rgb.read(), np.float32).reshape(self.h, self.w, 4)
            acc_rgb[o], acc_cov[o] = rgbc[..., :3], rgbc[..., 3]
            acc_w[o] = np.frombuffer(t_w.read(), np.float32).reshape(self.h, self.w, 4)[..., :n_c]
        return acc_rgb, acc_w, acc_cov

    def finish(self):
        if self.timed:
            self.ctx.finish()
        return time.perf_counter()

    def execute(self):
        plan, n_steps = self.plan, self.n_steps
        n_o = plan.n_outputs
        n_c = 3 if np.ndim(plan.aggregation[2]) == 2 else 1
        total = np.zeros((n_o, n_c), np.float64)
        all_tiles = np.ones(self.clusters.shape, np.uint8)
        states: dict[int, tuple] = {}
        pool: list[tuple] = []
        peak = 0
        timing = {"request": 0.0, "search": 0.0, "shade": 0.0, "aggregate": 0.0}
        searched = tiles_total = 0
        steps_done = 0
        for step in ex.traversal(plan, n_steps):
            i = step.index
            steps_done = i + 1
            self.radius = int(self.radii[i])
            t0 = self.finish()
            self.request(i)
            t1 = self.finish()
            if i == 0:
                cur, active = self.root_set, all_tiles
            else:
                cur = pool.pop() if pool else self._new_set()
                active = (ex.active_tiles(plan, self.clusters, i) if self.o.skip_tiles and self.o.search != "splat"
                          else all_tiles)
                if self.stop is not None and self.o.search != "splat":
                    active = (active.astype(bool) & ~self.stop.converged).astype(np.uint8)  # converged tiles stop
                self.search(states[step.parent], cur, active)
                searched += int(active.sum())
                tiles_total += active.size
            t2 = self.finish()
            lw = ex.light_weights(self.ldi, self.flow.domain, plan.samples[i])[: self.scene.n_lights]
            self.shade(cur, np.asarray(lw, np.float64), active)
            t3 = self.finish()
            outs, vals = ex.aggregation_row(plan, i)
            if outs.size:
                self.aggregate(cur, outs, vals)
                np.add.at(total, outs, vals)
            t4 = self.finish()
            for key, a, b in (("request", t0, t1), ("search", t1, t2), ("shade", t2, t3), ("aggregate", t3, t4)):
                timing[key] += b - a
            if self.o.on_sample is not None:
                self.o.on_sample(self.read_state(i, step.parent, cur, active))
            if self.o.on_step is not None:
                self.o.on_step(steps_done)
            for r in step.release:
                buf = states.pop(r, None)
                if buf is not None and buf is not self.root_set:
                    pool.append(buf)
            if step.keep:
                states[i] = cur
            elif i > 0:
                pool.append(cur)
            peak = max(peak, len(states))
            if i in self.ends and self.stop.end_level(self.ends[i], *self.read_accumulators()):
                break  # every tile has converged
        acc_rgb, acc_w, acc_cov = self.read_accumulators()
        if self.stop is not None:
            self.stop.apply(acc_rgb, acc_w, acc_cov)
        if self.o.on_accumulators is not None:
            self.o.on_accumulators(ex.Accumulators(acc_rgb, acc_w, acc_cov, total))
        n_steps = steps_done
        images = ex.finalize(acc_rgb, acc_w, total, self.o.premultiplied, acc_cov=acc_cov)
        n_warp = max(n_steps - 1, 0)
        info = {
            "executor": self.o.name, "steps": n_steps, "n_samples": plan.n_samples, "flow_layers": self.n_f,
            "request_ms_per_sample": 1e3 * timing["request"] / n_steps,
            "search_ms_per_sample": 1e3 * timing["search"] / max(n_warp, 1),
            "shade_ms_per_sample": 1e3 * timing["shade"] / n_steps,
            "aggregate_ms_per_sample": 1e3 * timing["aggregate"] / n_steps,
            "tiles_searched": searched, "tiles_total": tiles_total,
            "tile_searched_fraction": searched / tiles_total if tiles_total else 1.0,
            "nnf_sets_peak": peak + 1, "max_stack_depth": plan.max_stack_depth,
            "sorted_layers": self.scene.sorted, "pilot_chunks": self.n_chunks, "timed_with_finish": self.timed,
            "samples_warped": searched / max(all_tiles.size, 1), "levels": plan.n_levels,
            **(self.stop.stats() if self.stop is not None else {}),
        }
        return images, info


def replay(ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0, stats: dict | None = None,
           **options) -> dict[str, np.ndarray]:
    """Replay ``plan`` with OpenGL: ``{output name: (H, W, 4) float32 RGBA}`` (straight RGB, alpha
    = coverage). ``options`` go to :class:`GlExecutor`."""
    return GlExecutor(**options).replay(ldi, flow, plan, progressive=progressive, stats=stats)


__all__ = ["GlExecutor", "replay", "SEARCH_MODES", "MAX_BUFFER_BYTES"]
