"""One heavy frame across nodes: a plan split into N balanced parts (issue 14 item 4; paper §5.1,
§5.4).

The traversal is a depth-first pre-order of the sample tree (:mod:`flowschema.plan`), so a
contiguous range ``[a, b)`` of it is a union of subtrees (the maximal subtrees inside the range)
whose samples outside the range are exactly the root path of its first sample ``a``: the
ancestors of any sample of the range that precede ``a`` are ancestors of ``a`` (everything
between an ancestor and its descendant in a pre-order lies in the ancestor's subtree). Part k
of N is such a range: it **aggregates** the samples of its range and **warps through** the
root path of ``a`` (rendered / warped, aggregation weight 0) to reach them. Every sample is
aggregated by exactly one part, and each sample's image depends only on its root path (the
candidate key is a function of the current sample's flow, :mod:`gpu.executor`; a tile that
does not update keeps its parent's result), so the sums of the parts' accumulators
(:class:`gpu.executor.Accumulators`) are the whole replay's sums, up to the order of the float
additions.

:func:`part_plan` builds the part as a :class:`~flowschema.plan.Plan` of its own (the path, then
the range, in traversal order; stack operations recomputed; tile clusters, update rows and
levels kept), which the executors replay unchanged.

**Balance.** The cost of a step, in full-frame warps, is the fraction of the tiles it searches
(its cluster update row over the plan's tiles: the executors' ``samples_warped``; the root's 1,
it is rendered and shaded in full) plus :data:`STEP_OVERHEAD`, what a step costs beyond its
searched tiles (the flow requested around them, aggregation, the per-step passes); a part costs
its range plus its root path. :func:`split` picks the N - 1
cuts that minimise the most expensive part (bisection on the cap, greedy fill), so the longest
part is within one root path of the ideal (whole + path overhead) / N.

**The stop rule.** The stop rule of nested levels decides per tile from the whole image's
accumulators at each level's end, which no part sees. Parts therefore replay the fixed plan:
every level, no tile stopped (``--tolerance 0``); the merged image equals the single-process
replay with ``--tolerance 0``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from flowschema.plan import Plan
from gpu import executor as ex
from usd_plugin.errors import MinwarpError


#: cost of a step beyond its searched tiles, in full-frame warps: a least-squares fit of the CPU
#: executor's step times ``t = a + b f`` (f the searched fraction) gave a / b = 0.41 on garden
#: albedo at 128² and 256² and 0.11 on bouncing cubes stereo 64² (2 loaded cores, December 2026);
#: balancing by warps alone (0) left garden 256²'s part of 130 steps 1.3x slower than its part of
#: 60 steps with the same warps
STEP_OVERHEAD = 0.4


@dataclass(frozen=True)
class PartRange:
    """Part ``index`` (1-based) of ``count``: aggregates steps ``start:stop`` of the plan and
    warps through ``path`` (the ancestors of ``start``, root first, (m,) int64); ``cost`` in
    full-frame warps (:func:`step_costs`)."""

    index: int
    count: int
    start: int
    stop: int
    path: np.ndarray
    cost: float

    @property
    def samples(self) -> np.ndarray:
        """(m + stop - start,) int64: the plan's steps the part replays, in traversal order."""
        return np.concatenate([self.path, np.arange(self.start, self.stop, dtype=np.int64)])


def parse_part(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N) with 1 <= I <= N; MinwarpError otherwise."""
    try:
        i, n = (int(v) for v in str(text).split("/"))
    except ValueError:
        raise MinwarpError(f"--part {text!r}: expected I/N, e.g. 2/4") from None
    if n < 1 or not 1 <= i <= n:
        raise MinwarpError(f"--part {text}: I must be in 1..N and N >= 1")
    return i, n


def searched_fractions(plan: Plan) -> np.ndarray:
    """(n_s,) float64: the fraction of the plan's tiles each step searches (1 for the root and for
    a plan without tiling): the executors' ``samples_warped`` per step."""
    n_s = plan.n_samples
    cost = np.ones(n_s)
    clusters = np.asarray(plan.tile_clusters)
    upd = np.asarray(plan.cluster_updates)
    if clusters.size and upd.ndim == 2 and upd.shape[0] == n_s:
        if upd.shape[1] == 0:
            cost[1:] = 0.0
        else:
            count = np.bincount(clusters[clusters >= 0].ravel(), minlength=upd.shape[1])[: upd.shape[1]]
            cost[1:] = (upd[1:].astype(np.float64) @ count) / clusters.size
    return cost


def step_costs(plan: Plan) -> np.ndarray:
    """(n_s,) float64 cost of every step in full-frame warps (module docstring):
    :func:`searched_fractions` + :data:`STEP_OVERHEAD`."""
    return searched_fractions(plan) + STEP_OVERHEAD


def _path_costs(parent: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """(n_s,) the summed cost of each sample's ancestors (parents precede children)."""
    out = np.zeros(len(parent))
    for i in range(1, len(parent)):
        p = parent[i]
        out[i] = out[p] + cost[p]
    return out


def _ancestors(parent: np.ndarray, i: int) -> np.ndarray:
    path = []
    p = int(parent[i])
    while p >= 0:
        path.append(p)
        p = int(parent[p])
    return np.asarray(path[::-1], np.int64)


def split(plan: Plan, count: int) -> list[PartRange]:
    """The ``count`` balanced parts of ``plan`` (module docstring), in traversal order. A plan of
    fewer samples than parts leaves the last parts empty (``start == stop``: nothing to replay,
    zero sums), so a farm job's part count need not know the plan."""
    n_s = plan.n_samples
    count = int(count)
    if count < 1:
        raise MinwarpError(f"{count} parts: need at least 1")
    if count > n_s:
        empty = [PartRange(k + 1, count, n_s, n_s, np.zeros(0, np.int64), 0.0) for k in range(n_s, count)]
        return [dataclasses.replace(p, count=count) for p in split(plan, n_s)] + empty
    parent = np.asarray(plan.parent, np.int64)
    cost = step_costs(plan)
    prefix = np.concatenate([[0.0], np.cumsum(cost)])
    overhead = _path_costs(parent, cost)

    def cuts(cap: float) -> list[int] | None:
        out, a = [0], 0
        for k in range(count):
            left = count - k - 1  # parts still to come: one sample each at least
            if k == count - 1:
                b = n_s
            else:
                budget = cap - overhead[a] + prefix[a]
                b = int(np.searchsorted(prefix, budget + 1e-9, side="right")) - 1
                b = min(max(b, a + 1), n_s - left)
            if prefix[b] - prefix[a] + overhead[a] > cap + 1e-9:
                return None
            out.append(b)
            a = b
        return out

    lo, hi = prefix[-1] / count, prefix[-1] + overhead.max(initial=0.0) + 1.0
    best = cuts(hi)
    for _ in range(60):
        if hi - lo <= 1e-6 * max(hi, 1.0):
            break
        mid = 0.5 * (lo + hi)
        got = cuts(mid)
        if got is None:
            lo = mid
        else:
            hi, best = mid, got
    assert best is not None
    parts = []
    for k in range(count):
        a, b = best[k], best[k + 1]
        parts.append(PartRange(k + 1, count, a, b, _ancestors(parent, a),
                               float(prefix[b] - prefix[a] + overhead[a])))
    return parts


def balance(plan: Plan, parts: list[PartRange]) -> dict:
    """How balanced ``parts`` are: ``whole`` (the plan's cost), ``costs`` per part, ``overhead``
    (sum of the parts' costs over the whole: the root paths warped twice) and ``imbalance`` (the
    longest part over the ideal whole / N)."""
    whole = float(step_costs(plan).sum())
    costs = [p.cost for p in parts]
    return {"whole": whole, "costs": costs, "overhead": sum(costs) / whole if whole else 1.0,
            "imbalance": max(costs) / (whole / len(parts)) if whole else 1.0}


def restrict(plan: Plan, keep: np.ndarray, weighted: np.ndarray) -> Plan:
    """``plan`` replayed on the steps ``keep`` only ((m,) int64, increasing, closed under parents,
    starting at the root): their samples, tiles, update rows and levels, stack operations
    recomputed; aggregation rows kept where ``weighted`` ((m,) bool), empty elsewhere."""
    keep = np.asarray(keep, np.int64)
    weighted = np.asarray(weighted, bool)
    n_s, m = plan.n_samples, len(keep)
    if m == 0 or keep[0] != 0 or np.any(np.diff(keep) <= 0) or keep[-1] >= n_s or weighted.shape != (m,):
        raise ValueError("keep must be increasing sample indices from the root, with one weighted flag each")
    new = np.full(n_s, -1, np.int64)
    new[keep] = np.arange(m)
    old_parent = np.asarray(plan.parent, np.int64)[keep]
    parent = np.where(old_parent >= 0, new[np.maximum(old_parent, 0)], -1)
    if np.any(parent[1:] < 0):
        raise ValueError("keep is not closed under parents")
    has_children = np.zeros(m, bool)
    has_children[parent[1:]] = True
    pops = np.zeros(m, np.int32)
    stack: list[int] = []
    for i in range(m):
        if i:
            n_pop = 0
            while stack[-1] != parent[i]:
                stack.pop()
                n_pop += 1
            pops[i] = n_pop
        if has_children[i]:
            stack.append(i)
    indptr, indices, values = plan.aggregation
    indptr = np.asarray(indptr, np.int64)
    counts = np.where(weighted, indptr[keep + 1] - indptr[keep], 0)
    rows = np.concatenate([np.arange(indptr[k], indptr[k + 1]) for k, w in zip(keep, weighted) if w]
                          or [np.zeros(0, np.int64)]).astype(np.int64)
    upd = np.asarray(plan.cluster_updates)
    return dataclasses.replace(
        plan, samples=np.asarray(plan.samples)[keep], parent=parent.astype(np.int32), stack_pops=pops,
        stack_pushes=has_children.astype(np.uint8),
        cluster_updates=upd[keep] if upd.ndim == 2 and upd.shape[0] == n_s else upd,
        aggregation=(np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                     np.asarray(indices)[rows].astype(np.int64), np.asarray(values)[rows]),
        sample_level=None if plan.sample_level is None else np.asarray(plan.sample_level)[keep],
    )


def prefix(plan: Plan, progressive: float) -> Plan:
    """The plan of a progressive replay (the first ``ceil(progressive n_s)`` steps, as the
    executors replay them): a pre-order's prefix is closed under parents."""
    n = ex.n_progressive_steps(plan.n_samples, progressive)
    if n == plan.n_samples:
        return plan
    return restrict(plan, np.arange(n), np.ones(n, bool))


def part_plan(plan: Plan, part: PartRange) -> Plan:
    """The plan part ``part`` replays: its root path (weights zeroed), then its range."""
    keep = part.samples
    weighted = np.concatenate([np.zeros(len(part.path), bool), np.ones(part.stop - part.start, bool)])
    return restrict(plan, keep, weighted)


def plan_digest(plan: Plan) -> str:
    """32 hex digits of SHA-256 over the plan's replayed values (samples, tree, stack, tiles,
    aggregation, levels, outputs): parts of one frame must come from one plan."""
    import hashlib
    import json

    h = hashlib.sha256()
    arrays = (plan.samples, plan.parent, plan.stack_pops, plan.stack_pushes, plan.tile_clusters,
              plan.cluster_updates, *plan.aggregation, plan.b,
              np.zeros(0) if plan.sample_level is None else plan.sample_level,
              np.zeros(0) if plan.level_p is None else plan.level_p)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(json.dumps([plan.p, plan.tile_size, [(o.name, o.kind, o.params) for o in plan.outputs],
                         tuple(plan.domain.names)], sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def describe(parts: list[PartRange], plan: Plan) -> str:
    """One line: the parts' costs against the ideal."""
    b = balance(plan, parts)
    ideal = b["whole"] / len(parts)
    empty = sum(1 for p in parts if p.start == p.stop)
    return (f"{len(parts)} parts of {plan.n_samples} samples: cost {min(b['costs']):.1f}-{max(b['costs']):.1f} "
            f"full-frame warps (ideal {ideal:.1f}), longest {b['imbalance']:.3f}x the ideal, paths add "
            f"{100 * (b['overhead'] - 1):.2f} %" + (f"; {empty} parts empty (fewer samples than parts)" if empty else ""))


__all__ = ["PartRange", "parse_part", "searched_fractions", "step_costs", "STEP_OVERHEAD", "split", "balance", "restrict", "prefix", "part_plan",
           "plan_digest", "describe"]
