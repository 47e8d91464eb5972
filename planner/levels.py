"""Nested sample levels for error-targeted planning (issue 12; the paper's §5.1 grid, refined).

The plan's finest level is the CMJ grid of :mod:`planner.sampling` at the requested ``p`` (one
sample per cell of size ``1 / b``). Coarser levels keep a stratified subset of it:

- **nesting** (:func:`assign_levels`): at coarsening ``k`` (level ``L - 1 - k``) a coarse cell is
  a block of ``2^k`` fine cells along every jittered dimension (view dimensions are never
  coarsened: their grid lines are the outputs' views). Among the members of scale ``k - 1`` in a
  coarse cell (the representatives of its ``<= 2^n`` child blocks), one is kept, chosen by a hash
  of ``(seed, k, fine cell)``; the root ``s = 0`` is always kept. So the samples of level ``l``
  are a subset of those of level ``l + 1``, and each is uniform in its coarse cell (a uniformly
  chosen child block, uniform inside it): level l is a jittered stratified sample at ``2^k``
  times the cell size, as a Sobol'/CMJ prefix would be.
- **trees** (:func:`level_traversal`): the traversal visits the levels in order, coarse first.
  Level l's new samples (those not in a coarser level) and the root get their own sample tree
  (:func:`planner.tree.build_traversal`) at ``b_l = b / 2^(L-1-l)``: every edge of level l is
  at most 1 in the ``b_l``-weighted norm, so it moves a pixel at most ``p_l = p 2^(L-1-l)``
  pixels (Eq. 2), and the executors search those steps with radius ``ceil(p_l)``. Each level's
  tree hangs from the root (kept on the traversal stack throughout), so the levels follow one
  another in one depth-first pre-order and a level's last step is where its aggregate is known.

The estimate and the stop rule run in the executors (:class:`gpu.executor.StopRule`).
Deterministic for a seed; float64 samples, int64 indices.
"""

from __future__ import annotations

import math

import numpy as np

from planner import sampling, tree

#: most levels of a plan (the coarsest moves up to 2^(MAX_LEVELS - 1) p per edge)
MAX_LEVELS = 4


def level_count(cell_counts, is_view, max_levels: int = MAX_LEVELS) -> int:
    """Levels for a grid of ``cell_counts`` cells per dimension: one per halving of the most
    finely cut jittered dimension that still leaves it >= 2 cells (``floor(log2 c)``, at least
    1), at most ``max_levels``."""
    jittered = [int(c) for c, v in zip(cell_counts, is_view) if not v]
    c = max(jittered, default=1)
    return int(max(1, min(int(max_levels), int(math.floor(math.log2(max(c, 1)))))))


def assign_levels(index: np.ndarray, is_view, n_levels: int, seed: int = 0) -> np.ndarray:
    """(n,) int64 level of every grid sample (0 coarsest, ``n_levels - 1`` finest): the coarsest
    level it belongs to (module docstring). ``index`` (n, n_d) int64 grid cells of
    :func:`planner.sampling.sample_grid` (``cells=True``); row 0 is the root (always level 0)."""
    index = np.asarray(index, np.int64)
    n = index.shape[0]
    top = int(n_levels) - 1
    level = np.full(n, top, np.int64)
    if n == 0 or top == 0:
        level[:1] = 0
        return level
    jit = ~np.asarray(is_view, bool)
    span = index.max(axis=0, initial=0) + 2 if index.size else np.zeros(0, np.int64)
    fine = np.ravel_multi_index(tuple((index + 1).T), tuple(span)) if index.shape[1] else np.zeros(n, np.int64)
    member = np.ones(n, bool)
    for k in range(1, top + 1):
        coarse = index.copy()
        coarse[:, jit] = np.where(coarse[:, jit] >= 0, coarse[:, jit] >> k, -1)
        key = sampling._mix32(sampling._mix32(int(seed), k), fine).astype(np.int64)
        key[0] = -1  # the root is always kept
        rows = np.flatnonzero(member)
        order = np.lexsort((key[rows],) + tuple(coarse[rows].T[::-1]))
        sorted_rows = rows[order]
        c = coarse[sorted_rows]
        first = np.ones(sorted_rows.size, bool)
        first[1:] = np.any(c[1:] != c[:-1], axis=1)
        keep = np.zeros(n, bool)
        keep[sorted_rows[first]] = True
        keep[0] = True
        member &= keep
        level[member] = top - k
    return level


def level_traversal(grid: np.ndarray, level: np.ndarray, b: np.ndarray, seed: int = 0,
                    farthest_first: bool = False) -> tuple[tree.Traversal, np.ndarray]:
    """The traversal of nested levels (module docstring) and the (n_s,) int32 level of each step.

    ``grid`` (n, n_d) float64 with row 0 the root, ``level`` (n,) from :func:`assign_levels`,
    ``b`` (n_d,) the finest level's Eq. 2 bound. ``Traversal.grid_index`` maps steps to grid rows
    (-1: connection samples)."""
    grid = np.asarray(grid, np.float64)
    level = np.asarray(level, np.int64)
    n_levels = int(level.max(initial=0)) + 1
    samples, parent, grid_index, step_level = [grid[:1]], [np.array([-1], np.int64)], [np.array([0])], [np.array([0])]
    seconds: dict[str, float] = {}
    n = 1
    n_conn = 0
    for lv in range(n_levels):
        rows = np.flatnonzero(level == lv)
        rows = rows[rows != 0]
        if rows.size == 0:
            continue
        sub = np.concatenate([grid[:1], grid[rows]])
        trav = tree.build_traversal(sub, np.asarray(b, np.float64) / 2.0 ** (n_levels - 1 - lv), seed, farthest_first)
        for key, v in trav.seconds.items():
            seconds[key] = seconds.get(key, 0.0) + v
        m = len(trav.samples) - 1
        local = np.asarray(trav.parent[1:], np.int64)
        parent.append(np.where(local == 0, 0, local - 1 + n))
        samples.append(trav.samples[1:])
        gi = np.asarray(trav.grid_index[1:], np.int64)
        grid_index.append(np.where(gi > 0, rows[np.maximum(gi, 1) - 1], -1))
        step_level.append(np.full(m, lv))
        n += m
        n_conn += trav.n_connection
    all_samples = np.concatenate(samples)
    all_parent = np.concatenate(parent)
    pops, pushes, max_depth = tree.stack_ops(np.arange(n), all_parent)
    trav = tree.Traversal(all_samples, all_parent.astype(np.int32), pops.astype(np.int32), pushes, max_depth,
                          int(tree.tree_depths(all_parent).max(initial=0)), n_conn, seconds,
                          np.concatenate(grid_index))
    return trav, np.concatenate(step_level).astype(np.int32)
