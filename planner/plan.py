"""Plan a minimal warp (paper §5.1, §5.2, §5.4): from a flow model to a :class:`Plan`.

Stages, each timed (``Plan.planning_seconds``):

1. ``bounds``: Eq. 2 bound ``b`` and per-tile bounds (:mod:`planner.bounds`);
2. ``budget``: ``n_s`` from the grid of size 1/b; over ``max_samples`` it is an error naming
   what to change, or, with ``raise_p``, ``p`` grows until it fits (with a warning). The search
   is bounded: a budget below :func:`fewest_samples` (no p reaches it) is refused at once, and
   after :data:`MAX_RAISE_STEPS` steps it is an error; ``max_samples < 1`` is refused first;
3. ``sampling``: correlated multi-jittered grid, root included (:mod:`planner.sampling`);
4. ``graph`` / ``tree`` / ``connection`` / ``linearize`` / ``stack`` (:mod:`planner.tree`);
5. ``tiling``: flow AABBs, inverse-flow tile bounds, skipped tiles, k-means clusters and
   their update patterns along the traversal (:mod:`planner.tiles`);
6. ``aggregation``: the matrix A of the requested outputs (:mod:`planner.aggregation`);
   connection samples (inserted by connection sampling) carry no weight.

7. with ``tolerance > 0`` (issue 12), ``levels``: the grid is ordered as nested levels, coarse
   first, each level's edges at most ``p_l = p 2^(L-1-l)`` pixels (:mod:`planner.levels`); the
   cluster update patterns are those of the finest p at every level. ``p`` is then the finest step the
   refinement may reach; the plan carries ``tolerance``, and the executors estimate the error of
   every tile from consecutive levels and stop refining where it is below it
   (:class:`gpu.executor.StopRule`). ``tolerance = 0`` is today's fixed plan, byte for byte.

``--max-samples`` bounds the samples actually warped, connection samples included (measured:
connection sampling adds 0.65-0.9 samples per grid sample on CMJ grids, see
:func:`planner.tree.build_traversal`).
Deterministic: the same inputs and seed give the same plan, byte for byte once written.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from flowschema.flow import FlowModel
from flowschema.plan import DEFAULT_TOLERANCE, Plan  # noqa: F401  (DEFAULT_TOLERANCE: the commands')
from planner import aggregation, bounds, levels, sampling, tiles, tree
from usd_plugin.errors import MinwarpError

#: default largest number of samples a plan may have (--max-samples)
DEFAULT_MAX_SAMPLES = 200_000
#: most x1.05 steps :func:`fit_budget` takes raising p (1.05^2000 = 2e42)
MAX_RAISE_STEPS = 2000


def estimate_samples(b: np.ndarray, domain) -> int:
    """Samples of the grid of size 1/b (lens dims clipped to the disk: x pi/4), before connection sampling."""
    cells = sampling.grid_cells(b, domain)
    n = 1.0
    for name, c in zip(domain.names, cells):
        n *= c + 1 if name.startswith("view") else c
    if "lens_u" in domain.names:
        n *= math.pi / 4.0
    return int(math.ceil(n))


def fewest_samples(domain) -> int:
    """Fewest samples any ``--p`` can give on ``domain`` (one cell per dimension), before connection
    sampling: 1, times 2 per view dimension (a view grid keeps both ends), lens clipped to the disk."""
    return estimate_samples(np.zeros(domain.n_d), domain)


def check_max_samples(max_samples) -> int:
    """``--max-samples`` as an int >= 1, else one-line MinwarpError (0 or less cannot hold the root)."""
    if not max_samples >= 1:  # NaN too
        raise MinwarpError(f"--max-samples {max_samples}: must be >= 1 (the root sample alone is one)")
    return int(max_samples)


def check_plan_settings(p: float, tile: int, clusters: int, max_samples: int) -> int:
    """Refuse bad planning flags with one line (before any costly stage); returns ``max_samples``."""
    if not p > 0:
        raise MinwarpError(f"--p {p}: must be > 0 pixels")
    if tile < 1 or tile & (tile - 1):
        raise MinwarpError(f"--tile {tile}: must be a power of two")
    if clusters < 1:
        raise MinwarpError(f"--clusters {clusters}: must be >= 1")
    return check_max_samples(max_samples)


def fit_budget(b: np.ndarray, p: float, domain, max_samples: int, raise_p: bool, warn=None) -> tuple[np.ndarray, float]:
    """(b, p) within ``max_samples``: unchanged, or p raised (b scaled by p / p') when allowed.

    ``b`` (n_d,) samples per unit of s_d at ``p`` pixels. The search for p' multiplies p by 1.05
    per step and ends: it is refused up front when ``max_samples`` is below
    :func:`fewest_samples` (no p can reach it), and it takes at most :data:`MAX_RAISE_STEPS`
    steps (1.05^2000 = 2e42: far beyond any finite bound of a real shot), then a MinwarpError.
    """
    max_samples = check_max_samples(max_samples)
    b = np.asarray(b, np.float64)
    if not np.all(np.isfinite(b)):
        raise MinwarpError(f"--p {p:g}: the sample density b = speed / p is not finite ({b.tolist()}); "
                           "use a larger --p")
    n_s = estimate_samples(b, domain)
    if n_s <= max_samples:
        return b, p
    if not raise_p:
        active = [f"{n}: {math.ceil(v * 2)} cells" for n, v in zip(domain.names, b) if v > 0]
        raise MinwarpError(
            f"the plan needs n_s = {n_s} samples at --p {p:g} ({', '.join(active)}) but --max-samples is "
            f"{max_samples}: raise --p (a larger warp per step), allow it with --raise-p, raise --max-samples, "
            "or reduce the blur (a larger fStop, a shorter shutter, a smaller light)"
        )
    floor = fewest_samples(domain)
    if floor > max_samples:
        raise MinwarpError(
            f"--max-samples {max_samples} --raise-p: no --p fits, the domain [{', '.join(domain.names)}] needs at "
            f"least {floor} samples at any --p; use --max-samples >= {floor} or fewer views"
        )
    scale = 1.0
    steps = 0
    while estimate_samples(b / scale, domain) > max_samples:
        steps += 1
        if steps > MAX_RAISE_STEPS:
            raise MinwarpError(
                f"--raise-p: n_s = {n_s} at --p {p:g} does not fit --max-samples {max_samples} even at --p "
                f"{p * scale:.3g}; raise --max-samples or reduce the blur"
            )
        scale *= 1.05
    new_p = p * scale
    (warn or _warn)(f"plan: n_s = {n_s} > --max-samples {max_samples}: raised --p from {p:g} to {new_p:.3g} "
                    f"(n_s = {estimate_samples(b / scale, domain)})")
    return b / scale, new_p


def make_plan(
    flow: FlowModel,
    p: float = 1.0,
    tile: int = 16,
    clusters: int = 20,
    outputs: str = "single",
    max_samples: int = DEFAULT_MAX_SAMPLES,
    raise_p: bool = False,
    seed: int = 0,
    shutter: str = "box",
    farthest_first: bool = True,
    warn=None,
    tolerance: float = 0.0,
) -> Plan:
    """The plan of ``flow`` (see the module docstring). ``farthest_first`` orders children for
    progressive previews (the first part of the traversal already covers the domain);
    ``tolerance`` > 0 orders the samples as nested levels (step 7)."""
    max_samples = check_plan_settings(p, tile, clusters, max_samples)
    tolerance = check_tolerance(tolerance)
    domain = flow.domain
    specs = aggregation.parse_outputs(outputs, domain)
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    bnd = bounds.flow_bounds(flow, p, tile)
    seconds["bounds"], t = time.perf_counter() - t, time.perf_counter()
    b, p_used = fit_budget(bnd.b, p, domain, max_samples, raise_p, warn)
    seconds["budget"], t = time.perf_counter() - t, time.perf_counter()
    for _attempt in range(8):  # connection sampling adds samples the grid estimate cannot see
        step_level = None
        if tolerance > 0.0:
            grid, cells = sampling.sample_grid(b, domain, seed, cells=True)
            is_view = [n in sampling.VIEW_DIMENSIONS for n in domain.names]
            n_levels = levels.level_count(sampling.grid_cells(b, domain), is_view)
        if tolerance > 0.0 and n_levels > 1:
            grid_level = levels.assign_levels(cells, is_view, n_levels, seed)
            seconds["sampling"], t = time.perf_counter() - t, time.perf_counter()
            trav, step_level = levels.level_traversal(grid, grid_level, b, seed, farthest_first)
        else:
            grid = sampling.sample_grid(b, domain, seed)
            seconds["sampling"], t = time.perf_counter() - t, time.perf_counter()
            trav = tree.build_traversal(grid, b, seed, farthest_first)
        seconds.update(trav.seconds)
        t = time.perf_counter()
        n_s = len(trav.samples)
        if n_s <= max_samples:
            break
        if not raise_p:
            raise MinwarpError(
                f"the plan needs n_s = {n_s} samples ({len(grid)} on the grid + {n_s - len(grid)} connection "
                f"samples) at --p {p_used:g} but --max-samples is {max_samples}: raise --p, allow it with "
                "--raise-p, raise --max-samples, or reduce the blur"
            )
        scale = (n_s / max_samples) ** (1.0 / max(1, int(np.count_nonzero(b))))
        b, p_used = b / scale, p_used * scale
        (warn or _warn)(f"plan: {n_s} samples with connection sampling > --max-samples {max_samples}: "
                        f"raised --p to {p_used:.3g}")
    else:
        raise MinwarpError(f"could not fit the plan into --max-samples {max_samples} by raising --p "
                           f"(last try: n_s = {n_s} at p {p_used:.3g}); raise --max-samples")
    tile_b = bnd.tile_b * (p / p_used)
    aabbs = tiles.flow_aabbs(flow, tile)
    b_tilde = tiles.inverse_tile_bounds(aabbs, tile_b, tile)
    tile_clusters, cluster_bounds = tiles.cluster_tiles(b_tilde, clusters, seed)
    # the update patterns keep the finest p at every level: a tile that moved p pixels since its
    # last update shows a new image (levels only lengthen the edges, not what a tile may skip)
    updates, _ = tiles.cluster_updates(trav.samples, trav.parent, cluster_bounds)
    level_p = None if step_level is None else _level_p(step_level, p_used)
    seconds["tiling"], t = time.perf_counter() - t, time.perf_counter()
    weighted = trav.grid_index >= 0  # connection samples carry no weight
    agg = aggregation.aggregation_matrix(trav.samples, domain, specs, shutter=shutter, weight_mask=weighted)
    seconds["aggregation"] = time.perf_counter() - t
    return Plan(
        domain=domain,
        p=float(p_used),
        b=np.asarray(b, np.float64),
        samples=trav.samples,
        parent=trav.parent,
        stack_pops=trav.stack_pops,
        stack_pushes=trav.stack_pushes,
        tile_size=int(tile),
        tile_clusters=tile_clusters.astype(np.int32),
        cluster_bounds=np.asarray(cluster_bounds, np.float64),
        cluster_updates=updates.astype(np.uint8),
        aggregation=agg,
        outputs=specs,
        seed=int(seed),
        planning_seconds=seconds,
        tolerance=float(tolerance),
        sample_level=step_level,
        level_p=level_p,
    )


def check_tolerance(tolerance) -> float:
    """``--tolerance`` as a float >= 0 (0: the fixed plan), else a one-line MinwarpError."""
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance >= 0.0):
        raise MinwarpError(f"--tolerance {tolerance}: must be a finite number >= 0 (0: the fixed plan)")
    return float(tolerance)


def _level_p(step_level: np.ndarray, p: float) -> np.ndarray:
    """(L,) float64 largest pixel motion per edge of each level: ``p 2^(L-1-l)``."""
    n_levels = int(step_level.max(initial=0)) + 1
    return float(p) * 2.0 ** (n_levels - 1 - np.arange(n_levels, dtype=np.float64))


def _warn(message: str) -> None:
    print(f"minwarp: warning: {message}", file=sys.stderr)


def replay_work(plan: Plan, n_flow_layers: int, height: int, width: int, steps: int | None = None) -> tuple[int, int]:
    """What replaying the first ``steps`` samples (default all) of ``plan`` touches, in flow-layer
    pixels x samples: (every pixel at every step: the request, shading and aggregation passes;
    the pixels of the tiles searched, i.e. not skipped and in a cluster that updates, at every
    step but the root's). ``height`` x ``width``: the image; ``n_flow_layers``: F."""
    n = plan.n_samples if steps is None else max(1, min(int(steps), plan.n_samples))
    every = int(n) * int(n_flow_layers) * int(height) * int(width)
    clusters = np.asarray(plan.tile_clusters)
    if clusters.size == 0:  # no tiling: every tile is searched at every step
        return every, (n - 1) * int(n_flow_layers) * int(height) * int(width)
    t = int(plan.tile_size)
    n_ty, n_tx = clusters.shape
    rows = np.minimum(t, height - t * np.arange(n_ty)).clip(0)
    cols = np.minimum(t, width - t * np.arange(n_tx)).clip(0)
    tile_px = rows[:, None] * cols[None, :]  # (n_ty, n_tx) pixels of each tile inside the image
    updates = np.asarray(plan.cluster_updates)
    if updates.ndim != 2 or updates.shape[1] == 0:
        return every, 0
    k = updates.shape[1]
    per_cluster = np.bincount(clusters[clusters >= 0].ravel(), weights=tile_px[clusters >= 0].ravel(), minlength=k)[:k]
    searched = float(updates[1:n].astype(np.float64).sum(axis=0) @ per_cluster)
    return every, int(round(searched)) * int(n_flow_layers)
