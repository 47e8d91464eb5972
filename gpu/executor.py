"""What every plan executor shares (paper §5.3, §5.4): the :class:`Executor` protocol and pure
NumPy helpers, so the CPU executor (:mod:`gpu.cpu`) and a GL one agree by construction.

Conventions (both executors):

- **Flow layers.** One per LDI surface layer (``surface:k``) and per shadow layer
  (``shadow:k:light``), see :mod:`flowschema.flow`. Screen positions are pixels, x right, y
  down, the centre of pixel ``(row j, column i)`` at ``(i + 0.5, j + 0.5)``; depth is camera
  depth (positive in front).
- **NNF.** Per flow layer an ``(H, W)`` int32 field: for output pixel x the flat index
  ``row * W + column`` of its source pixel in that layer, -1 = undefined; plus the source's
  depth at the current sample (float32). The root NNF is the identity on valid pixels.
- **Per-pixel layer sorting** (§5.3.3, :func:`sort_layers`): the covered layers of every pixel
  are pushed to the back (a pixel with n surfaces uses layers L-n..L-1, in front-to-back
  order), so a background seen alone is on the same layer as where it is seen behind a
  foreground and is not wiped by it. Shadow flow layers follow their surface: ``shadow:k:l`` of
  a pixel moves with layer k's surface to its sorted layer. Executors work on the sorted layers;
  :attr:`Prepared.layer_of` maps back to the LDI's own layer numbers.
- **Candidate order.** A source r (valid in its layer) at sample s is *accepted* for output
  pixel x when ``||x - q||_inf < m(r)``, with ``q = f(0, s)(r)`` and m the magnification at
  r (§5.3.1): the half-width of the bounding box of the warped pixel ``J [-1/2, 1/2]^2``,
  ``m = max(|J_xx| + |J_xy|, |J_yx| + |J_yy|) / 2`` clamped to :data:`M_MIN`..:data:`M_MAX`. A
  source covers its own footprint and no more (a larger m, such as J's spectral radius, grows
  every silhouette by up to half a pixel and over-covers motion-blurred edges; measured on
  Dancing Dummies at 128 x 128 it put the coverage 0.05 too high on 5 % of the pixels). Among accepted candidates the smallest
  ``key = q_z + DISTANCE_WEIGHT * |q_z| * ||x - q||_2`` wins, ties to the smaller flat source
  index: nearest depth wins (Alg. 1, 2), and on one surface (depths within a few per cent) the
  source that lands closest to x. The key is a function of the current sample's flow alone, so
  a minimal warp that finds the optimum has no memory of the path (no error accumulation).
  The comparison runs in float64 on the float32 flow. The same order picks the surface layer of
  a pixel across layers (the z-test between layers: occlusion). :func:`forward_splat_reference`
  is the brute-force optimum under this order.
- **Environment.** A root ray that passes every surface of the LDI (fewer covered layers than
  the render's layer budget :attr:`flowschema.ldi.Ldi.max_layers`, :attr:`Prepared.escapes`)
  ends in the empty environment: black, coverage 0, as
  the ground truth sees a ray that hits nothing. At a sample where no surface layer has an
  accepted candidate for x, x shows the environment when x's root ray escapes; otherwise x is
  *undefined* (a disocclusion of something the LDI did not capture).
- **Sub-pixel coverage** (past the paper's §6.4 limit, :mod:`planner.ldi_aa`): every covered
  texel has a coverage alpha in (0, 1] (:attr:`Prepared.alpha`; 1 for a one-ray-per-pixel
  LDI). A pixel shows its surface candidates in the candidate order composited front to back,
  ``rgb = sum_j T_j alpha_j c_j`` with ``T_j = prod_{i<j} (1 - alpha_i)``, until one is opaque;
  its coverage is ``1 - prod_j (1 - alpha_j)``: the rest is the environment where the
  pixel's root ray escapes, else a surface the LDI lacks there (undefined), and the composite is
  renormalised over the covered part (coverage 1). With every alpha 1 this is the front
  candidate alone, bit for bit.
- **Aggregation** (§5.4): output o accumulates ``A[i, o] * rgb_i`` (premultiplied by the
  pixel's coverage), ``A[i, o]`` and ``A[i, o] * coverage_i`` over the samples where the pixel is defined (per channel for RGB
  weights; coverage with the channel mean): undefined samples are left out and the weights
  renormalised over the defined ones. RGB is the mean over covered samples (straight; the
  premultiplied form is the mean over defined samples, the environment counting black), alpha
  the coverage fraction of the defined samples. Float64 accumulators, float32 RGBA out.
- **Nested levels and the stop rule** (issue 12, :class:`StopRule`): a plan with levels
  (:attr:`flowschema.plan.Plan.sample_level`) searches step i with radius
  ``search_radius(level_p[level_i])`` (:func:`step_radii`). When a level ends, the executor
  hands its accumulators (every sample so far, pending tile weights flushed) to the stop rule,
  which forms the premultiplied result ``I_l`` of the nested set and, from level 1 on, the
  per-pixel difference to the previous level's result ``I_(l-1)``,
  ``d(x) = mean_o mean_c |I_l - I_(l-1)| / (mean_c I_l + RELATIVE_ERROR_EPS)`` (mean over the
  outputs o and the RGB channels c). The estimated error of ``I_l`` at x is
  ``estimate_gain(n) d(x)`` (:func:`estimate_gain`), its mean over a tile the tile's estimate. A
  tile whose estimate is below the tolerance has converged: its result is frozen at ``I_l`` and
  it is never searched or shaded again (it joins the tiles that do not update, so its
  neighbours see its last NNF in their halo); the others refine with the next level; the
  replay ends when every tile has converged. CPU and GL run this same code on their
  accumulators (float64 on the CPU, float32 on GL), so their NNFs agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator, Protocol, runtime_checkable

import numpy as np

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import Plan
from usd_plugin.errors import MinwarpError

#: weight of the landing distance (pixels) against depth in the candidate key (relative depth)
DISTANCE_WEIGHT = 0.02
#: search modes of the executors (gpu/cpu.py describes them): Alg. 2, Alg. 1, and the point-splat competitor
SEARCH_MODES = ("occlusion", "direct", "splat")
#: magnification bounds (the acceptance half-width, pixels); M_MIN a hair over half a pixel, so
#: a source landing exactly half-way between two pixels is accepted by both (the key decides)
M_MIN = 0.5 + 2.0**-10
M_MAX = 8.0
#: one-sided differences are used for the Jacobian where forward and backward differences
#: disagree by more than this (pixels): a discontinuity of the layer (an occlusion edge)
JACOBIAN_JUMP = 0.5
#: texels of the 2x2 sub-pixel fetch must be within this relative depth of the NNF's source
SUBPIXEL_DEPTH_TOLERANCE = 0.05
#: lights whose light sample (light_u, light_v) goes through the elliptical disk map
ELLIPTICAL_LIGHT_KINDS = ("disk", "sphere", "distant")


#: brightness floor of the relative error (scene-linear radiance; ~ sRGB 0.15): see :class:`StopRule`
RELATIVE_ERROR_EPS = 0.02


@runtime_checkable
class Executor(Protocol):
    """Replays a minimal-warp plan: ``{output name: (H, W, 4) float32 RGBA}`` (straight RGB,
    alpha = coverage). ``progressive`` replays the first ``ceil(progressive * n_s)`` steps;
    ``stats`` (a dict) receives timings and counters."""

    name: str

    def replay(
        self, ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0, stats: dict | None = None
    ) -> dict[str, np.ndarray]: ...


# --- flow layers and sorting ---------------------------------------------------------------------


def parse_layer_sources(sources, n_layers: int) -> list[tuple[str, int, int]]:
    """``[(kind, ldi layer, light or -1)]`` of every flow layer; MinwarpError if ill-formed."""
    out = []
    for src in sources:
        parts = str(src).split(":")
        try:
            if parts[0] == "surface" and len(parts) == 2:
                item = ("surface", int(parts[1]), -1)
            elif parts[0] == "shadow" and len(parts) == 3:
                item = ("shadow", int(parts[1]), int(parts[2]))
            else:
                raise ValueError
        except ValueError:
            raise MinwarpError(f"flow layer source {src!r} is neither 'surface:k' nor 'shadow:k:light'") from None
        if not 0 <= item[1] < n_layers:
            raise MinwarpError(f"flow layer source {src!r} names LDI layer {item[1]}; the LDI has {n_layers}")
        out.append(item)
    return out


def sort_layers(coverage: np.ndarray) -> np.ndarray:
    """(L, H, W) int: the LDI layer at each sorted layer, -1 = empty (paper §5.3.3).

    Every pixel's covered layers keep their front-to-back order and are pushed to the back.
    """
    cov = np.asarray(coverage, bool)
    n_layers = cov.shape[0]
    dest = n_layers - cov.sum(axis=0)[None] + np.cumsum(cov, axis=0) - 1
    src = np.full(cov.shape, -1, np.int64)
    k, y, x = np.nonzero(cov)
    src[dest[k, y, x], y, x] = k
    return src


def _gather(a: np.ndarray, src: np.ndarray, fill=0) -> np.ndarray:
    """a (L, H, W, ...) gathered at layer src (L', H, W) (-1: ``fill``)."""
    _, h, w = src.shape
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    out = a[np.maximum(src, 0), yy[None], xx[None]]
    out[src < 0] = fill
    return out


@dataclass
class Prepared:
    """An LDI and its flow model on sorted layers, as the executors read them.

    Flow layers: ``L`` surface layers first (flow layer k = sorted surface layer k), then the
    shadow layers; ``shadow_index[k, l]`` is the flow layer of (sorted layer k, light l) or -1.
    """

    height: int
    width: int
    n_layers: int
    n_lights: int
    lit: bool
    color: np.ndarray  # (L, H, W, 3) float32
    albedo: np.ndarray  # (L, H, W, 3) float32
    irradiance: np.ndarray  # (L, H, W, n_l, 3) float32
    visibility: np.ndarray  # (L, H, W, n_l) float32
    depth: np.ndarray  # (L, H, W) float32 (root depth; inf where empty)
    coverage: np.ndarray  # (L, H, W) bool
    alpha: np.ndarray  # (L, H, W) float32 sub-pixel coverage, (0, 1] where covered (flowschema.ldi)
    layer_of: np.ndarray  # (L, H, W) int: the LDI's layer at each sorted layer, -1 empty
    root: np.ndarray  # (F, H, W, 3) float32
    weights: np.ndarray  # (F, H, W, K, 3) float32 or float16 (the flow model's, kept)
    valid: np.ndarray  # (F, H, W) bool: flow and (for surfaces) coverage
    flow_kind: np.ndarray  # (F,) int8: 0 surface, 1 shadow
    flow_layer: np.ndarray  # (F,) int32: sorted LDI layer whose pixels the flow layer moves
    flow_light: np.ndarray  # (F,) int32: light of a shadow layer, -1 for surfaces
    shadow_index: np.ndarray  # (L, n_l) int32
    escapes: np.ndarray  # (H, W) bool: the root ray passes every LDI surface (see the module)
    sorted: bool = True
    extra: dict = field(default_factory=dict)

    @property
    def n_flow_layers(self) -> int:
        return int(self.root.shape[0])

    @property
    def identity_nnf(self) -> np.ndarray:
        """(F, H, W) int32 root NNF: identity where valid, -1 elsewhere."""
        idx = np.arange(self.height * self.width, dtype=np.int32).reshape(self.height, self.width)
        return np.where(self.valid, idx[None], np.int32(-1)).astype(np.int32)


def prepare(ldi: Ldi, flow: FlowModel, sort: bool = True) -> Prepared:
    """Check that ``ldi`` and ``flow`` belong together and lay them out on sorted layers."""
    n_layers, h, w = ldi.depth.shape
    if flow.root.shape[1:3] != (h, w):
        raise MinwarpError(f"flow model is {flow.root.shape[2]}x{flow.root.shape[1]} pixels, the LDI {w}x{h}")
    sources = parse_layer_sources(flow.layer_sources, n_layers)
    if len(sources) != flow.n_layers:
        raise MinwarpError(f"flow model has {flow.n_layers} layers but {len(sources)} layer sources")
    n_lights = int(ldi.visibility.shape[-1]) if ldi.visibility.ndim == 4 else 0
    for kind, _, light in sources:
        if kind == "shadow" and not 0 <= light < n_lights:
            raise MinwarpError(f"flow layer 'shadow:*:{light}' names light {light}; the LDI has {n_lights}")
    surface_flow = np.full(n_layers, -1, np.int64)
    shadow_flow = np.full((n_layers, max(n_lights, 1)), -1, np.int64)
    for f, (kind, k, light) in enumerate(sources):
        if kind == "surface":
            surface_flow[k] = f
        else:
            shadow_flow[k, light] = f
    cov = ldi.coverage
    src = sort_layers(cov) if sort else np.where(cov, np.arange(n_layers)[:, None, None], -1)
    identity = np.all((src == np.arange(n_layers)[:, None, None]) | (src < 0) & ~cov)
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    irr = ldi.irradiance if n_lights else np.zeros((n_layers, h, w, 0, 3), np.float32)
    vis = ldi.visibility if n_lights else np.zeros((n_layers, h, w, 0), np.float32)
    if identity:
        color, albedo, depth, coverage, alpha = ldi.color, ldi.albedo, ldi.depth, cov, ldi.alpha
    else:
        color, albedo, irr, vis, alpha = (_gather(a, src) for a in (ldi.color, ldi.albedo, irr, vis, ldi.alpha))
        depth = _gather(ldi.depth, src, np.inf)
        coverage = src >= 0

    # flow layers on sorted layers: L surfaces, then (sorted layer, light) shadow layers
    index: list[np.ndarray] = []  # (H, W) flow layer to gather from, -1 = none
    kinds, layers, lights = [], [], []
    for k in range(n_layers):
        s = src[k]
        index.append(np.where(s >= 0, surface_flow[np.maximum(s, 0)], -1))
        kinds.append(0), layers.append(k), lights.append(-1)
    shadow_index = np.full((n_layers, n_lights), -1, np.int32)
    for light in range(n_lights):
        if not np.any(shadow_flow[:, light] >= 0):
            continue
        for k in range(n_layers):
            s = src[k]
            fi = np.where(s >= 0, shadow_flow[np.maximum(s, 0), light], -1)
            if np.any(fi >= 0):
                shadow_index[k, light] = len(index)
                index.append(fi)
                kinds.append(1), layers.append(k), lights.append(light)
    index_a = np.stack(index)  # (F', H, W)
    single = []  # per new flow layer: the one flow layer it reads (-1: none), None if several
    for j in range(len(index)):
        u = np.unique(index_a[j][index_a[j] >= 0])
        single.append(int(u[0]) if u.size == 1 else (-1 if u.size == 0 else None))
    if all(g is not None for g in single):
        g = np.maximum(np.asarray(single, np.int64), 0)
        if np.array_equal(g, np.arange(flow.n_layers)):
            root, weights, valid = flow.root, flow.weights, flow.valid & (index_a >= 0)  # no copy
        else:
            root, weights, valid = flow.root[g], flow.weights[g], flow.valid[g] & (index_a >= 0)
    else:
        yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
        fi = np.maximum(index_a, 0)
        root = flow.root[fi, yy[None], xx[None]]
        weights = flow.weights[fi, yy[None], xx[None]]
        valid = flow.valid[fi, yy[None], xx[None]] & (index_a >= 0)
        root[index_a < 0] = 0.0
        weights[index_a < 0] = 0.0
    valid = valid & coverage[np.asarray(layers)]
    return Prepared(
        height=h, width=w, n_layers=n_layers, n_lights=n_lights,
        lit=(ldi.shading != "albedo" and n_lights > 0),
        color=f32(color), albedo=f32(albedo), irradiance=f32(irr), visibility=f32(vis),
        depth=f32(depth), coverage=np.ascontiguousarray(coverage), alpha=f32(np.where(coverage, alpha, 0.0)),
        layer_of=src,
        root=f32(root), weights=_offsets(weights), valid=np.ascontiguousarray(valid),
        flow_kind=np.asarray(kinds, np.int8), flow_layer=np.asarray(layers, np.int32),
        flow_light=np.asarray(lights, np.int32), shadow_index=shadow_index,
        escapes=np.ascontiguousarray(cov.sum(axis=0) < ldi.max_layers), sorted=not identity,
    )


def _offsets(weights: np.ndarray) -> np.ndarray:
    """Pilot offsets kept in the model's precision (float16 or float32; another dtype to float32)."""
    return np.ascontiguousarray(weights, weights.dtype if weights.dtype in (np.float16, np.float32) else np.float32)


# --- per-sample inputs ---------------------------------------------------------------------------


def light_weights(ldi: Ldi, domain, s: np.ndarray) -> np.ndarray:
    """(n_l,) float64 sampling weight w_l(s) of every light at sample s.

    Disk, sphere and distant lights map (light_u, light_v) through the elliptical disk map and
    carry :func:`planner.lights.elliptical_weight` (4/pi at the centre, mean 1 over the square),
    also at the root sample; rect and dome lights, and domains without light dimensions, 1.
    """
    n_l = len(ldi.light_kinds) if ldi.light_kinds else (ldi.visibility.shape[-1] if ldi.visibility.ndim == 4 else 0)
    w = np.ones(n_l)
    names = tuple(domain.names)
    if "light_u" not in names and "light_v" not in names:
        return w
    u = float(s[names.index("light_u")]) if "light_u" in names else 0.0
    v = float(s[names.index("light_v")]) if "light_v" in names else 0.0
    a = math.sqrt(max(1.0 - 0.5 * v * v, 1e-300))
    b = math.sqrt(max(1.0 - 0.5 * u * u, 1e-300))
    ew = abs(a * b - (u * v) ** 2 / (4.0 * a * b)) / (math.pi / 4.0)  # planner.lights.elliptical_weight
    for i, kind in enumerate(ldi.light_kinds[:n_l]):
        if kind in ELLIPTICAL_LIGHT_KINDS:
            w[i] = ew
    return w


def search_radius(p: float) -> int:
    """The p-neighbourhood radius of the search: ceil(p), at least 1."""
    return max(1, int(math.ceil(float(p) - 1e-9)))


#: tile size of the executors' own grid when a plan has no tiling (all tiles update at every step)
DEFAULT_TILE = 32


def tile_grid(plan: Plan, height: int, width: int) -> tuple[np.ndarray, int]:
    """((n_ty, n_tx) int32 cluster per tile (-1 skipped), tile size). A plan without tiling
    (``tile_clusters`` empty) gets a grid of :data:`DEFAULT_TILE` whose tiles all update.
    MinwarpError if the plan's tile grid does not fit the image."""
    t = int(plan.tile_size) if plan.tile_size else 0
    clusters = np.asarray(plan.tile_clusters)
    if t <= 0 or clusters.size == 0:
        t = DEFAULT_TILE
        return np.zeros((-(-height // t), -(-width // t)), np.int32), t
    shape = (-(-height // t), -(-width // t))
    if clusters.shape != shape:
        raise MinwarpError(
            f"plan tiles are {clusters.shape[1]}x{clusters.shape[0]} of {t} px; a {width}x{height} "
            f"image needs {shape[1]}x{shape[0]}"
        )
    n_c = int(np.asarray(plan.cluster_updates).shape[1]) if np.ndim(plan.cluster_updates) == 2 else 0
    if np.shape(plan.cluster_updates)[0] != plan.n_samples:
        raise MinwarpError(f"plan: cluster_updates has {np.shape(plan.cluster_updates)[0]} rows, expected {plan.n_samples}")
    if clusters.max(initial=-1) >= n_c:
        raise MinwarpError(f"plan tile cluster {int(clusters.max())} has no update pattern ({n_c} clusters)")
    return clusters.astype(np.int32), t


def active_tiles(plan: Plan, clusters: np.ndarray, i: int) -> np.ndarray:
    """(n_ty, n_tx) uint8: tiles searched at step i (cluster >= 0 and it updates at step i)."""
    upd = np.asarray(plan.cluster_updates)
    if np.asarray(plan.tile_clusters).size == 0:
        return np.ones(clusters.shape, np.uint8)
    if upd.ndim != 2 or upd.shape[1] == 0:
        return np.zeros(clusters.shape, np.uint8)
    row = np.concatenate([upd[i].astype(bool), [False]])
    return row[np.where(clusters >= 0, clusters, upd.shape[1])].astype(np.uint8)


def step_radii(plan: Plan, n_steps: int | None = None) -> np.ndarray:
    """(n_steps,) int64 search radius of every step: ``search_radius`` of its level's p (of
    ``plan.p`` for a plan without levels)."""
    n = plan.n_samples if n_steps is None else int(n_steps)
    step_p = plan.step_p()[:n]
    if np.any(~np.isfinite(step_p)) or np.any(step_p <= 0):
        raise MinwarpError("plan: a level's p is not a finite number > 0")
    return np.array([search_radius(v) for v in step_p], np.int64)


def relative_error(test: np.ndarray, ref: np.ndarray, eps: float = RELATIVE_ERROR_EPS) -> np.ndarray:
    """(..., H, W) float64 per-pixel relative error ``mean_c |test_c - ref_c| / (mean_c ref_c + eps)``
    of RGB images (..., H, W, >= 3) (premultiplied, scene-linear; ``eps`` the brightness floor,
    :data:`RELATIVE_ERROR_EPS`): the error ``--tolerance`` and the measured error use."""
    t = np.asarray(test, np.float64)[..., :3]
    r = np.asarray(ref, np.float64)[..., :3]
    return np.abs(t - r).mean(axis=-1) / (np.abs(r).mean(axis=-1) + eps)


def estimate_gain(n_dims: int) -> float:
    """Factor from the difference of two consecutive nested levels to the estimated error of the
    finer one. Level l has ``2^n`` times the samples of level l-1 (n coarsened dimensions); at
    the Monte Carlo rate ``N^-1/2`` the error shrinks by ``r = 2^(-n/2)`` per level, and for errors
    of independent sign ``|I_l - I_(l-1)| ~ e_l sqrt(1 + 1/r^2)``, so
    ``e_l = r / sqrt(1 + r^2) |I_l - I_(l-1)|``. (A stratified grid converges faster, which
    would give a smaller r; measured on Space Station 128², time + lens, the smaller r of the
    stratified rate ``N^-(1/2 + 1/(2n))`` under-estimated the error of stopping early by 2-2.3x,
    this one by 1.4-1.7x: see ``tools.bench.tolerance``.)"""
    r = 2.0 ** (-max(int(n_dims), 1) / 2.0)
    return r / math.sqrt(1.0 + r * r)


def level_ends(plan: Plan, n_steps: int) -> dict[int, int]:
    """{step: level} of the last step of every level within the first ``n_steps`` (a plan with
    levels; {} without); MinwarpError when the levels are not in traversal order."""
    if plan.sample_level is None:
        return {}
    lv = np.asarray(plan.sample_level, np.int64)
    if lv.shape != (plan.n_samples,) or np.any(np.diff(lv) < 0) or lv[0] != 0 or lv.max() >= plan.n_levels:
        raise MinwarpError("plan: sample levels must start at 0, rise along the traversal and match levelP")
    ends = {int(i): int(lv[i]) for i in np.flatnonzero(np.diff(lv) != 0) if i < n_steps}
    if n_steps == plan.n_samples:
        ends[plan.n_samples - 1] = int(lv[-1])
    return ends


class StopRule:
    """The per-tile error estimate and stop rule of nested levels (module docstring).

    ``tolerance`` (mean relative error, :func:`relative_error`), the tile grid ``(n_ty, n_tx)``
    of ``tile`` px over an ``h`` x ``w`` image, ``n_dims`` the coarsened sample dimensions.
    :meth:`end_level` takes the executor's accumulators at a level's end; :attr:`converged`
    (n_ty, n_tx) bool tells which tiles stop; :meth:`apply` puts the frozen results back before
    :func:`finalize`; :attr:`pixel_estimate` (H, W) float64 is the estimated error of what each
    pixel shows (NaN before level 1 ends)."""

    def __init__(self, tolerance: float, grid: tuple[int, int], tile: int, h: int, w: int, n_dims: int,
                 guard: int = 0):
        self.tolerance = float(tolerance)
        self.guard = int(guard)
        self.tile, self.h, self.w = int(tile), int(h), int(w)
        self.converged = np.zeros(grid, bool)
        self.tile_level = np.full(grid, -1, np.int64)
        self.pixel_estimate = np.full((h, w), np.nan)
        self.gain = estimate_gain(n_dims)
        self.levels_done = 0
        self._prev = None
        self._frozen_mask = np.zeros((h, w), bool)
        self._frozen: tuple | None = None

    def _pixels(self, tiles: np.ndarray) -> np.ndarray:
        """(H, W) bool: the pixels of the (n_ty, n_tx) tile mask."""
        t = self.tile
        return np.repeat(np.repeat(tiles, t, axis=0), t, axis=1)[: self.h, : self.w]

    def end_level(self, level: int, acc_rgb: np.ndarray, acc_w: np.ndarray, acc_cov: np.ndarray) -> bool:
        """Level ``level`` ended with the accumulators acc_rgb (n_o, H, W, 3), acc_w (n_o, H, W, C)
        and acc_cov (n_o, H, W) of every sample so far; True when every tile has converged."""
        w = np.broadcast_to(acc_w, acc_rgb.shape)
        cur = np.divide(acc_rgb, w, out=np.zeros(acc_rgb.shape), where=w > 0)
        open_tiles = ~self.converged
        self.tile_level[open_tiles] = level
        if self._prev is not None:
            d = relative_error(self._prev, cur).mean(axis=0) * self.gain  # (H, W), mean over outputs
            t = self.tile
            n_ty, n_tx = self.converged.shape
            pad = np.zeros((n_ty * t, n_tx * t))
            pad[: self.h, : self.w] = d
            count = np.zeros_like(pad)
            count[: self.h, : self.w] = 1.0
            est = pad.reshape(n_ty, t, n_tx, t).sum(axis=(1, 3)) / count.reshape(n_ty, t, n_tx, t).sum(axis=(1, 3))
            open_px = self._pixels(open_tiles)
            self.pixel_estimate[open_px] = d[open_px]
            newly = open_tiles & (est < self.tolerance)
            if newly.any():
                px = self._pixels(newly)
                if self._frozen is None:
                    self._frozen = (np.zeros_like(acc_rgb), np.zeros_like(acc_w), np.zeros_like(acc_cov))
                for dst, src in zip(self._frozen, (acc_rgb, acc_w, acc_cov)):
                    dst[:, px] = src[:, px]
                self._frozen_mask |= px
                self.converged |= newly
        self._prev = cur
        self.levels_done = level + 1
        return bool(self.converged.all())

    def apply(self, acc_rgb: np.ndarray, acc_w: np.ndarray, acc_cov: np.ndarray) -> None:
        """Put the frozen results of the converged tiles into the final accumulators (in place)."""
        if self._frozen is not None:
            px = self._frozen_mask
            for dst, src in zip((acc_rgb, acc_w, acc_cov), self._frozen):
                dst[:, px] = src[:, px]

    @property
    def estimated_error(self) -> float:
        """Mean over the output frame's pixels (inside the LDI's guard band) of
        :attr:`pixel_estimate`; NaN before level 1 ends."""
        g = self.guard if 2 * self.guard < min(self.h, self.w) else 0
        e = self.pixel_estimate[g: self.h - g, g: self.w - g]
        return float(np.mean(e)) if e.size and np.all(np.isfinite(e)) else float("nan")

    def stats(self) -> dict:
        """The replay's ``stats`` keys of the stop rule."""
        return {"tolerance": self.tolerance, "estimated_error": self.estimated_error,
                "levels_replayed": self.levels_done,
                "converged_fraction": float(self.converged.mean()) if self.converged.size else 1.0,
                "tiles_final_level": [int(np.count_nonzero(self.tile_level == lv)) for lv in range(self.levels_done)],
                "tile_level": self.tile_level.tolist()}


def make_stop_rule(plan: Plan, tolerance: float | None, grid: tuple[int, int], tile: int, h: int, w: int,
                   guard: int = 0):
    """The :class:`StopRule` of a replay, None for a plan without levels. ``tolerance``: None for
    the plan's; 0 replays every level (the estimate is still made); ``guard`` the LDI's guard band
    (px), left out of the reported estimate."""
    if plan.sample_level is None:
        return None
    tol = float(plan.tolerance if tolerance is None else tolerance)
    if not (math.isfinite(tol) and tol >= 0.0):
        raise MinwarpError(f"--tolerance {tolerance}: must be a finite number >= 0")
    n_dims = sum(1 for name in plan.domain.names if not name.startswith("view"))
    return StopRule(tol, grid, tile, h, w, n_dims, guard)


def n_progressive_steps(n_samples: int, fraction: float) -> int:
    """Steps replayed for a progressive fraction: ceil(f * n_s), at least 1, at most n_s."""
    if not (0.0 < float(fraction) <= 1.0):
        raise MinwarpError(f"progressive fraction must be in (0, 1], got {fraction}")
    return max(1, min(n_samples, int(math.ceil(float(fraction) * n_samples - 1e-9))))


def check_plan(plan: Plan, flow: FlowModel) -> None:
    n_s = plan.n_samples
    if n_s < 1 or np.any(np.asarray(plan.samples[0]) != 0.0):
        raise MinwarpError("plan: sample 0 must be the root s = 0")
    if plan.samples.shape[1] != flow.domain.n_d or tuple(plan.domain.names) != tuple(flow.domain.names):
        raise MinwarpError(
            f"plan samples the domain {tuple(plan.domain.names)}, the flow model {tuple(flow.domain.names)}"
        )
    for name, a in (("parent", plan.parent), ("stack_pops", plan.stack_pops), ("stack_pushes", plan.stack_pushes)):
        if np.shape(a) != (n_s,):
            raise MinwarpError(f"plan: {name} has shape {np.shape(a)}, expected ({n_s},)")
    indptr, indices, values = plan.aggregation
    if len(indptr) != n_s + 1 or (len(indices) and (np.min(indices) < 0 or np.max(indices) >= plan.n_outputs)):
        raise MinwarpError("plan: aggregation matrix does not match the samples and outputs")
    if np.ndim(values) not in (1, 2) or (np.ndim(values) == 2 and np.shape(values)[1] != 3):
        raise MinwarpError(f"plan: aggregation values have shape {np.shape(values)}, expected (nnz,) or (nnz, 3)")


# --- traversal -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Step:
    """One step of the traversal: produce ``index`` from ``parent`` (-1 for the root); keep its
    state if ``keep`` (a later sample warps from it); states of ``release`` may be dropped after
    the step (their last child was this step)."""

    index: int
    parent: int
    keep: bool
    release: tuple[int, ...]


def traversal(plan: Plan, n_steps: int | None = None) -> Iterator[Step]:
    """The plan's traversal with its stack ops checked (the parent of every step is on top).

    States are released as soon as their last child has been produced, so at most
    ``max_stack_depth + 1`` are alive (fewer when a sample's children come early).
    """
    n_s = plan.n_samples
    n = n_s if n_steps is None else n_steps
    parent = np.asarray(plan.parent, np.int64)
    last_child = np.full(n_s, -1, np.int64)
    for i in range(1, n):
        last_child[parent[i]] = i
    stack: list[int] = []
    for i in range(n):
        pops = int(plan.stack_pops[i])
        if pops > len(stack):
            raise MinwarpError(f"plan: step {i} pops {pops} entries from a stack of {len(stack)}")
        if pops:
            del stack[len(stack) - pops:]
        if i == 0:
            if parent[0] != -1:
                raise MinwarpError("plan: the root sample has a parent")
        elif not stack or stack[-1] != parent[i]:
            top = stack[-1] if stack else None
            raise MinwarpError(f"plan: step {i} warps from sample {parent[i]} but the stack top is {top}")
        keep = bool(plan.stack_pushes[i]) and last_child[i] > i
        if plan.stack_pushes[i]:
            stack.append(i)
        release = (int(parent[i]),) if i > 0 and last_child[parent[i]] == i else ()
        yield Step(i, int(parent[i]), keep, release)


# --- aggregation ---------------------------------------------------------------------------------


def aggregation_row(plan: Plan, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(outputs (n,) int64, weights (n, C) float64) of sample i; C = 1 or 3 (RGB weights).

    Fresh writable arrays (a plan read from a file holds read-only ones), so the numba kernels
    see one array type whatever the plan's origin and compile once."""
    indptr, indices, values = plan.aggregation
    a, b = int(indptr[i]), int(indptr[i + 1])
    vals = np.array(values[a:b], np.float64)
    if vals.ndim == 1:
        vals = vals[:, None]
    return np.array(indices[a:b], np.int64), np.ascontiguousarray(vals)


def finalize(acc_rgb: np.ndarray, acc_w: np.ndarray, total: np.ndarray, premultiplied: bool = False,
             acc_cov: np.ndarray | None = None) -> np.ndarray:
    """(n_o, H, W, 4) float32 RGBA from the accumulators: acc_rgb (n_o, H, W, 3), acc_w
    (n_o, H, W, C) and total (n_o, C) = sum of A over the replayed samples.

    With ``acc_cov`` (n_o, H, W), the minimal-warp executors' form (module docstring): alpha =
    acc_cov / mean(acc_w), undefined samples renormalised away. Without it (the forward-warping
    competitors, which cannot tell a hole from the environment): alpha = mean(acc_w) / total,
    every sample that leaves the pixel empty counting as empty.
    """
    w = np.broadcast_to(acc_w, acc_rgb.shape)
    premult = np.divide(acc_rgb, w, out=np.zeros_like(acc_rgb), where=w > 0)
    w_mean = acc_w.mean(axis=-1)
    if acc_cov is not None:
        alpha = np.divide(acc_cov, w_mean, out=np.zeros(w_mean.shape), where=w_mean > 0)
        alpha = np.clip(alpha, 0.0, 1.0)
        rgb = np.divide(premult, alpha[..., None], out=np.zeros_like(premult), where=alpha[..., None] > 0)
        out = premult if premultiplied else rgb
        return np.concatenate([out, alpha[..., None]], axis=-1).astype(np.float32)
    mean_total = total.mean(axis=-1)
    alpha = np.divide(w_mean, mean_total[:, None, None], out=np.zeros(w_mean.shape),
                      where=mean_total[:, None, None] > 0)
    alpha = np.clip(alpha, 0.0, 1.0)
    rgb = premult * alpha[..., None] if premultiplied else premult
    return np.concatenate([rgb, alpha[..., None]], axis=-1).astype(np.float32)


@dataclass
class Accumulators:
    """A replay's un-normalised sums before :func:`finalize` (§5.4; the module docstring's
    *Aggregation*): what an executor hands its ``on_accumulators`` callback, and what the parts
    of one frame replayed on several nodes add up (:mod:`gpu.parts`).

    ``rgb`` (n_o, H, W, 3): sum of ``A[i, o] * rgb_i`` (premultiplied by coverage) over the
    samples where the pixel is defined; ``weight`` (n_o, H, W, C): sum of ``A[i, o]`` there (C = 1,
    or 3 for RGB weights); ``coverage`` (n_o, H, W): sum of ``mean_c A[i, o] * coverage_i``;
    ``total`` (n_o, C): sum of A over the replayed samples. Float64 (the GL executor's float32
    sums widened); the stop rule's frozen tiles already put back. Sums of disjoint sample sets add
    (:meth:`__add__`), and :meth:`finalize` of the sum is the replay of the union."""

    rgb: np.ndarray
    weight: np.ndarray
    coverage: np.ndarray
    total: np.ndarray

    def __add__(self, other: "Accumulators") -> "Accumulators":
        if self.rgb.shape != other.rgb.shape or self.weight.shape != other.weight.shape:
            raise MinwarpError(f"accumulators of shapes {self.rgb.shape} and {other.rgb.shape} do not add")
        return Accumulators(self.rgb + other.rgb, self.weight + other.weight, self.coverage + other.coverage,
                            self.total + other.total)

    def crop(self, guard: int) -> "Accumulators":
        """The sums of the frame inside a ``guard`` px band (see :func:`gpu.outputs.crop_guard_band`)."""
        g = int(guard)
        if g == 0:
            return self
        return Accumulators(self.rgb[:, g:-g, g:-g], self.weight[:, g:-g, g:-g], self.coverage[:, g:-g, g:-g],
                            self.total)

    def finalize(self, premultiplied: bool = False) -> np.ndarray:
        """(n_o, H, W, 4) float32 RGBA: :func:`finalize` of these sums."""
        return finalize(self.rgb, self.weight, self.total, premultiplied, acc_cov=self.coverage)


def warmup_case(size: int = 4, lit: bool = True) -> tuple[Ldi, FlowModel, Plan]:
    """A tiny two-layer, two-sample (ldi, flow, plan) whose replay makes numba compile every
    kernel of an executor (numba compiles on the first call), so timings exclude JIT time. The
    flow moves by half a pixel per unit of time; ``lit`` adds one rect light."""
    from flowschema.domain import SampleDomain
    from flowschema.plan import OutputSpec
    from usd_plugin.snapshot import CameraState

    h = w = size
    n_l = 1 if lit else 0
    depth = np.full((2, h, w), 5.0, np.float32)
    depth[1] = 9.0
    yy, xx = np.mgrid[0:h, 0:w]
    root = np.stack(np.broadcast_arrays(xx + 0.5, yy + 0.5, depth), axis=-1).astype(np.float32)
    zeros = lambda *s: np.zeros(s, np.float32)  # noqa: E731
    ldi = Ldi(color=zeros(2, h, w, 3), depth=depth, position=zeros(2, h, w, 3), normal=zeros(2, h, w, 3),
              albedo=zeros(2, h, w, 3), object_id=np.zeros((2, h, w), np.int32),
              prim_id=np.zeros((2, h, w), np.int32), bary=zeros(2, h, w, 2), irradiance=zeros(2, h, w, n_l, 3),
              visibility=zeros(2, h, w, n_l), camera=CameraState("/c", np.eye(4), 5.0, 3.6, 3.6), time=0.0,
              frame=0.0, light_kinds=("rect",) * n_l, shading="lit" if lit else "albedo")
    dom = SampleDomain(("time",))
    weights = zeros(2, h, w, 2, 3)
    weights[..., 1, 0] = 0.5
    flow = FlowModel(domain=dom, pilots=np.array([[0.0], [1.0]]), root=root, weights=weights,
                     valid=np.ones((2, h, w), bool), kernel_scale=2.0)
    plan = Plan(domain=dom, p=1.0, b=np.ones(1), samples=np.array([[0.0], [0.5]]),
                parent=np.array([-1, 0], np.int32), stack_pops=np.zeros(2, np.int32),
                stack_pushes=np.array([1, 0], np.uint8), tile_size=0, tile_clusters=np.zeros((0, 0), np.int32),
                cluster_bounds=np.zeros((0, 1)), cluster_updates=np.zeros((2, 0), np.uint8),
                aggregation=(np.array([0, 1, 2]), np.zeros(2, np.int64), np.full(2, 0.5)),
                outputs=(OutputSpec("beauty", "single"),))
    return ldi, flow, plan


# --- brute-force reference -----------------------------------------------------------------------


def candidate_key(qx, qy, qz, cx, cy):
    """Key of the candidate order (see the module docstring), float64; with the inf-norm distance."""
    qx, qy, qz = (np.asarray(a, np.float64) for a in (qx, qy, qz))
    dx = np.abs(cx - qx)
    dy = np.abs(cy - qy)
    key = qz + DISTANCE_WEIGHT * np.abs(qz) * np.sqrt(dx * dx + dy * dy)
    return key, np.maximum(dx, dy)


def forward_splat_reference(flow: np.ndarray, magnification: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 'theoretical optimum' (brute force): every valid source pixel of every flow layer is
    splatted to every output pixel that accepts it, and the candidate order keeps the best.

    flow (F, H, W, 3) float32 at the sample, magnification (F, H, W), valid (F, H, W).
    Returns (nnf (F, H, W) int32, depth (F, H, W) float32). Pure NumPy, for tests.
    """
    n_f, h, w = valid.shape
    nnf = np.full((n_f, h, w), -1, np.int32)
    depth = np.full((n_f, h, w), np.inf, np.float32)
    for f in range(n_f):
        ry, rx = np.nonzero(valid[f])
        q = flow[f, ry, rx]
        m = magnification[f, ry, rx].astype(np.float64)
        reach = int(math.ceil(float(m.max(initial=1.0)))) + 1
        tgt, keys, srcs = [], [], []
        base_x = np.floor(q[:, 0].astype(np.float64)).astype(np.int64)
        base_y = np.floor(q[:, 1].astype(np.float64)).astype(np.int64)
        for oy in range(-reach, reach + 1):
            for ox in range(-reach, reach + 1):
                tx, ty = base_x + ox, base_y + oy
                inside = (tx >= 0) & (tx < w) & (ty >= 0) & (ty < h)
                key, dinf = candidate_key(q[:, 0], q[:, 1], q[:, 2], tx + 0.5, ty + 0.5)
                ok = inside & (dinf < m)
                tgt.append((ty * w + tx)[ok])
                keys.append(key[ok])
                srcs.append((ry * w + rx)[ok])
        tgt_a, key_a, src_a = (np.concatenate(a) for a in (tgt, keys, srcs))
        if tgt_a.size == 0:
            continue
        order = np.lexsort((src_a, key_a, tgt_a))
        tgt_a, src_a = tgt_a[order], src_a[order]
        first = np.ones(tgt_a.size, bool)
        first[1:] = tgt_a[1:] != tgt_a[:-1]
        nnf.reshape(n_f, -1)[f, tgt_a[first]] = src_a[first]
        sy, sx = np.divmod(src_a[first], w)
        depth.reshape(n_f, -1)[f, tgt_a[first]] = flow[f, sy, sx, 2]
    return nnf, depth


def pick_layers(flow: np.ndarray, nnf: np.ndarray, surface_layers) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel the surface flow layer (-1 undefined) and source that the candidate order picks
    among ``surface_layers`` (the z-test across layers); NumPy, for tests."""
    _, h, w = nnf.shape
    best_key = np.full((h, w), np.inf)
    best_layer = np.full((h, w), -1, np.int32)
    best_src = np.full((h, w), -1, np.int32)
    cy, cx = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    for f in surface_layers:
        r = nnf[f]
        ok = r >= 0
        sy, sx = np.divmod(np.maximum(r, 0), w)
        q = flow[f, sy, sx]
        key, _ = candidate_key(q[..., 0], q[..., 1], q[..., 2], cx, cy)
        better = ok & (key < best_key)
        best_key[better] = key[better]
        best_layer[better] = f
        best_src[better] = r[better]
    return best_layer, best_src
