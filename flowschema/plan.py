"""The minimal-warp plan (paper §5.1, §5.2, §5.4): samples, traversal, tiles, aggregation.

A :class:`Plan` is what the runtime replays. Samples are in traversal order: sample 0 is the
root ``s = 0`` (rendered, not warped); step ``i >= 1`` produces sample ``i`` by a minimal warp
from its parent ``parent[i]`` (an earlier sample). The traversal is the depth-first pre-order of
the sample tree, so the parent of step i is always on a small stack:

- before step i, pop ``stack_pops[i]`` entries: the parent is then the top of the stack;
- after step i, push sample i when ``stack_pushes[i]`` is 1 (it has children still to come).

Tiles (``tile_size`` pixels square, row-major) belong to a cluster (``tile_clusters``, -1 =
skipped: the inverse flow never moves there); cluster c updates at step i when
``cluster_updates[i, c]`` (otherwise its pixels keep the parent's inverse warp).
Aggregation is a sparse matrix A (n_s x n_o) in CSR form over samples: output image o is
``sum_i A[i, o] * image_i`` over defined pixels, renormalised where pixels are undefined.
All arrays are NumPy; the file form is the ``MinwarpPlan_1`` prim (see :mod:`flowschema.usd_io`).

**Nested levels** (issue 12, error-targeted planning; :mod:`planner.levels`). A plan made with a
tolerance > 0 orders its samples as ``L`` nested levels: ``sample_level[i]`` is the level of step
i (level 0 the coarsest); the grid samples of levels ``<= l`` are a stratified subset of those of
level ``l + 1``, and the traversal visits the levels one after the other (each level a subtree
set hanging from the root), so an executor knows every level's aggregate when the level ends.
Level l's edges move a pixel at most ``level_p[l]`` pixels (``level_p[L - 1] == p``, each
coarser level twice the next). ``tolerance`` is the error the executors' stop rule aims at
(:mod:`gpu.executor`, :class:`~gpu.executor.StopRule`). A plan without levels
(``sample_level is None``, tolerance 0) is today's fixed plan.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flowschema.domain import SampleDomain

#: default ``--tolerance`` of ``plan``, ``bake`` and ``render`` (estimated mean relative RGB error,
#: :func:`gpu.executor.relative_error`), from the tolerance sweep (``tools.bench.tolerance``, the five
#: example shots at 128², lit, December 2026): at 0.02 SSIM stays within 0.006 of the fixed p = 1
#: plan on every shot at 128² lit with 2.2x fewer samples warped (geometric mean; 0.76x-6.5x), but
#: garden albedo 256² loses 0.013 (.987 -> .974; .978 at 0.01, .983 at 0.005): the estimate sees
#: sampling error only. At 0.005 the demo's lit and albedo SSIMs stay within 0.004 of the fixed plan
DEFAULT_TOLERANCE = 0.005


@dataclass(frozen=True)
class OutputSpec:
    """One output image: ``name`` (e.g. 'beauty', 'left', 'view_2_3', 'frame_0001'),
    ``kind`` ('single' | 'stereo' | 'lightfield' | 'upsample') and JSON-able ``params``."""

    name: str
    kind: str
    params: dict = field(default_factory=dict)


@dataclass
class Plan:
    domain: SampleDomain
    p: float  # largest pixel motion per tree edge (pixels)
    b: np.ndarray  # (n_d,) float64: Eq. 2 bound, samples per unit of s_d (max speed in px per unit / p)
    samples: np.ndarray  # (n_s, n_d) float64 in traversal order; samples[0] == 0
    parent: np.ndarray  # (n_s,) int32: parent sample of each sample; parent[0] == -1
    stack_pops: np.ndarray  # (n_s,) int32: entries popped before step i (0 for the root)
    stack_pushes: np.ndarray  # (n_s,) uint8: 1 if sample i is pushed after step i
    tile_size: int
    tile_clusters: np.ndarray  # (n_tiles_y, n_tiles_x) int32: cluster per tile, -1 = skipped
    cluster_bounds: np.ndarray  # (k, n_d) float64: per-cluster inverse-flow bound b~ (k-means centre)
    cluster_updates: np.ndarray  # (n_s, k) uint8: cluster c updates at step i
    aggregation: tuple[np.ndarray, np.ndarray, np.ndarray]  # CSR: indptr (n_s+1,), indices, values (nnz,) or (nnz, 3) RGB
    outputs: tuple[OutputSpec, ...]
    seed: int = 0
    planning_seconds: dict[str, float] = field(default_factory=dict)
    tolerance: float = 0.0  # the stop rule's target: estimated mean relative |RGB error| (gpu.executor)
    sample_level: np.ndarray | None = None  # (n_s,) int32 level of each step (0 coarsest), None: one level
    level_p: np.ndarray | None = None  # (L,) float64 largest pixel motion per edge of each level (pixels)

    @property
    def n_levels(self) -> int:
        return 1 if self.sample_level is None else int(len(self.level_p))

    def step_p(self) -> np.ndarray:
        """(n_s,) float64: the largest pixel motion of the edge that produces each step."""
        if self.sample_level is None:
            return np.full(self.n_samples, float(self.p))
        return np.asarray(self.level_p, np.float64)[np.asarray(self.sample_level, np.int64)]

    def level_summary(self) -> list[dict]:
        """Per level: ``level``, ``p``, ``steps`` (warps of the level, connection samples included),
        ``weighted`` (samples of the level that carry aggregation weight) and ``samples`` (weighted
        samples of this level and the coarser ones: the nested set the level's aggregate averages)."""
        level = np.zeros(self.n_samples, np.int64) if self.sample_level is None else np.asarray(self.sample_level)
        indptr = np.asarray(self.aggregation[0])
        weighted = np.diff(indptr) > 0
        out, cum = [], 0
        for lv in range(self.n_levels):
            sel = level == lv
            n_w = int(np.count_nonzero(sel & weighted))
            cum += n_w
            out.append({"level": lv, "p": float(self.step_p()[sel][0]) if sel.any() else float(self.p),
                        "steps": int(np.count_nonzero(sel)), "weighted": n_w, "samples": cum})
        return out

    @property
    def n_samples(self) -> int:
        return int(self.samples.shape[0])

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def tree_depth(self) -> int:
        """Longest root-to-leaf path, in edges."""
        depth = np.zeros(self.n_samples, np.int64)
        for i in range(1, self.n_samples):
            depth[i] = depth[self.parent[i]] + 1
        return int(depth.max(initial=0))

    @property
    def max_stack_depth(self) -> int:
        """Most inverse warps held at once by the traversal stack (replays the stack ops)."""
        size = best = 0
        for i in range(self.n_samples):
            size -= int(self.stack_pops[i])
            size += int(self.stack_pushes[i])
            best = max(best, size)
        return best

    def aggregation_dense(self) -> np.ndarray:
        """(n_s, n_o) or (n_s, n_o, 3) float64 dense A (for tests and small plans)."""
        indptr, indices, values = self.aggregation
        a = np.zeros((self.n_samples, self.n_outputs) + np.shape(values)[1:])
        for i in range(self.n_samples):
            a[i, indices[indptr[i] : indptr[i + 1]]] = values[indptr[i] : indptr[i + 1]]
        return a

    @property
    def skipped_tile_fraction(self) -> float:
        return float(np.mean(self.tile_clusters < 0)) if self.tile_clusters.size else 0.0
