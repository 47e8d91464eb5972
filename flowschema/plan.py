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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flowschema.domain import SampleDomain

PLAN_FORMAT_VERSION = 1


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
