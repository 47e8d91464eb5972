"""The sample tree and its traversal (paper §5.1, steps iii-vii).

From the samples of :mod:`planner.sampling` to the replayable traversal of a
:class:`flowschema.plan.Plan`:

iii. **bounded distance graph** (:func:`distance_graph`): edges between samples whose b-weighted
     distance ``||(s_i - s_j) * b||_2`` (the paper's b-weighted Euclidean norm) is at most a
     radius, from a k-d tree (``cKDTree.query_pairs``), never n_s^2 work. A length of 1 moves a
     pixel by at most p along one dimension; along a diagonal the Eq. 2 bound alone allows up to
     sqrt(n_d) p when several dimensions peak at one pixel (measured on the example shots: at
     most 1.015 p, ``tests/planner/test_plan.py``).
iv.  **shortest-path tree** (:func:`shortest_path_tree`) from the root ``s = 0``: breadth-first,
     or, with edge weights, Dijkstra; ties (children explored in a seeded random order) broken by
     a seeded random relabelling of the nodes. Unreachable samples raise
     :class:`DisconnectedGraphError`; :func:`bridge_components` connects the graph beforehand.
v.   **connection sampling** (:func:`connection_sampling`): a tree edge longer than 1 becomes a
     straight chain of ``2^k`` edges (``k = ceil(log2 length)``, recursive midpoints), all <= 1.
vi.  **linearization** (:func:`linearize`): depth-first pre-order from the root, children in
     seeded random order or farthest-first (subtree mean against the centroid of what was
     visited).
vii. **traversal stack** (:func:`stack_ops`): pops before / pushes after each step, as in the
     :class:`~flowschema.plan.Plan` docstring; :func:`replay_stack` simulates it.

Why the plan's graph radius is 2 (1.5 above 2-D, :func:`graph_radius`), not 1: with one fully
jittered sample per ``1/b`` cell, two samples in neighbouring cells are up to ``sqrt(n_d + 3)``
apart, and the radius-1 graph falls apart into tiny components (2-D CMJ: ~0.35 edges and ~0.65
components per sample). A spanning tree of it needs a long edge per component, and the tree that
needs the fewest (the minimum spanning tree) is thousands of edges deep, i.e. a stack thousands
of inverse warps deep. A shortest-path tree over the wider graph, weighted by the warps each edge
will cost after connection sampling (:func:`edge_warps`), keeps the tree shallow (the stack
small); the price is connection samples on most of its edges (measured: ~0.9 n_s in 2-D, ~0.67
n_s in 3-D), where the paper saw them "occasionally". :func:`build_traversal` runs the chain.

Sample arrays are ``(n, n_d) float64`` in domain coordinates; ``b`` is ``(n_d,) float64`` in
samples per unit of ``s_d`` (Eq. 2, divided by p). Index arrays are int64 (:func:`build_traversal`
returns the Plan dtypes int32 / uint8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

#: b-weighted radius of the graph :func:`build_traversal` builds, by n_d (see the module docstring):
#: 2 up to 2-D, 1.5 above (3-D: 2.3x fewer edges, ~0.67 instead of ~0.88 n_s connection samples,
#: a ~1.35x deeper tree)
GRAPH_RADIUS = {1: 2.0, 2: 2.0}
GRAPH_RADIUS_HIGH_D = 1.5
#: extra cost of an inserted (connection) sample in the tree's edge weights, in warps: a tie-break
#: toward edges that need no midpoint (larger values trade stack depth for fewer samples)
INSERT_COST = 1e-3
#: slack on "edge length <= 1" for floating-point chains (b-weighted units)
LENGTH_TOLERANCE = 1e-12


class DisconnectedGraphError(ValueError):
    """Some samples cannot be reached from the root through the graph's edges."""


# --- iii. graph ----------------------------------------------------------------------------------


def graph_radius(n_d: int) -> float:
    """The graph radius :func:`build_traversal` uses for an ``n_d``-dimensional domain."""
    return GRAPH_RADIUS.get(int(n_d), GRAPH_RADIUS_HIGH_D)


def distance_graph(samples: np.ndarray, b: np.ndarray, radius: float = 1.0) -> np.ndarray:
    """(m, 2) int64 edges ``i < j`` with b-weighted distance ``<= radius`` (k-d tree, no n^2)."""
    from scipy.spatial import cKDTree

    x = _scaled(samples, b)
    if len(x) < 2:
        return np.zeros((0, 2), np.int64)
    edges = cKDTree(x).query_pairs(float(radius), output_type="ndarray")
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    return edges


def edge_lengths(samples: np.ndarray, b: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(m,) float64 b-weighted lengths of edges (m, 2), in units of p pixels."""
    x = _scaled(samples, b)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    return np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=-1)


def edge_warps(samples: np.ndarray, b: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(m,) float64 warps each edge costs after connection sampling: ``2^ceil(log2 length)``, >= 1."""
    x = _scaled(samples, b)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    delta = x[edges[:, 0]] - x[edges[:, 1]]
    squared = np.einsum("ij,ij->i", delta, delta)
    warps = np.where(squared <= 1.0, 1.0, 2.0)
    far = np.flatnonzero(squared > 4.0)
    warps[far] = 2.0 ** _halvings(np.sqrt(squared[far]))
    return warps


def bridge_components(samples: np.ndarray, b: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """``edges`` plus the fewest, shortest extra edges that make the graph connected, (m', 2) int64.

    The extra edges (bridges) form a minimum spanning tree over the graph's connected components,
    with the shortest b-weighted sample pair between two components as their distance (candidate
    pairs from each sample's 16 nearest neighbours; components those miss are attached one by
    one to their nearest sample outside). A bridge longer than 1 becomes a straight chain of
    inserted samples in :func:`connection_sampling`.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree
    from scipy.spatial import cKDTree

    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    n = len(samples)
    n_comp, label = _components(n, edges)
    if n_comp <= 1:
        return edges
    x = _scaled(samples, b)
    tree = cKDTree(x)
    dist, nbr = tree.query(x, k=min(n, 16))
    dist, nbr = dist.reshape(n, -1), nbr.reshape(n, -1)
    src = np.repeat(np.arange(n), nbr.shape[1])
    dst, d = nbr.ravel(), dist.ravel()
    cross = (dst < n) & (label[src] != label[np.minimum(dst, n - 1)])
    src, dst, d = src[cross], dst[cross], d[cross]
    # the shortest pair per component pair, then an MST over components
    la, lb = np.minimum(label[src], label[dst]), np.maximum(label[src], label[dst])
    first = np.lexsort((d, lb, la))
    la, lb, src, dst, d = la[first], lb[first], src[first], dst[first], d[first]
    keep = np.ones(len(la), bool)
    keep[1:] = (la[1:] != la[:-1]) | (lb[1:] != lb[:-1])
    la, lb, src, dst, d = la[keep], lb[keep], src[keep], dst[keep], d[keep]
    graph = coo_matrix((d + 1e-300, (la, lb)), shape=(n_comp, n_comp)).tocsr()
    mst = minimum_spanning_tree(graph).tocoo()
    key = la * n_comp + lb  # sorted (lexsort above)
    hit = np.searchsorted(key, np.minimum(mst.row, mst.col).astype(np.int64) * n_comp
                          + np.maximum(mst.row, mst.col))
    out = np.concatenate([edges, np.stack([src[hit], dst[hit]], axis=-1)])
    return _attach_rest(x, out)


def _attach_rest(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Attach the components still apart from sample 0's to their nearest outside sample, one by one."""
    from scipy.spatial import cKDTree

    n = len(x)
    extra = []
    while True:
        n_comp, label = _components(n, np.concatenate([edges, np.asarray(extra, np.int64).reshape(-1, 2)]))
        if n_comp <= 1:
            break
        inside = np.flatnonzero(label == label[0])
        outside = np.flatnonzero(label != label[0])
        d, j = cKDTree(x[inside]).query(x[outside])
        best = int(np.argmin(d))
        extra.append((int(inside[j[best]]), int(outside[best])))
    return np.concatenate([edges, np.asarray(extra, np.int64).reshape(-1, 2)])


# --- iv. shortest-path tree ----------------------------------------------------------------------


def shortest_path_tree(n: int, edges: np.ndarray, root: int = 0, seed: int = 0,
                       weights: np.ndarray | None = None) -> np.ndarray:
    """(n,) int64 parent of each sample in a shortest-path tree from ``root``; ``parent[root] = -1``.

    Unweighted: breadth-first search (fewest edges to the root). With ``weights`` ((m,) float64,
    > 0, e.g. :func:`edge_warps`): Dijkstra. Among equally short paths the choice is random
    (seeded): the nodes are relabelled by a seeded permutation before the (scipy, C) search, so
    children are explored in a seeded random order. Raises :class:`DisconnectedGraphError` when a
    sample is unreachable (call :func:`bridge_components` first).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, dijkstra

    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    if not 0 <= root < n:
        raise ValueError(f"root {root} is not a sample index in [0, {n})")
    if n == 1:
        return np.full(1, -1, np.int64)
    perm = np.random.default_rng([seed, 1]).permutation(n)  # new label of each old node
    inv = np.argsort(perm)
    if weights is None:
        data = np.ones(len(edges))
    else:
        data = np.asarray(weights, np.float64).reshape(-1)
        if data.shape != (len(edges),) or np.any(~(data > 0)):
            raise ValueError("weights must be (m,) and > 0 (a zero weight would drop the edge)")
    a, c = perm[edges[:, 0]], perm[edges[:, 1]]
    graph = coo_matrix((np.concatenate([data, data]), (np.concatenate([a, c]), np.concatenate([c, a]))),
                       shape=(n, n)).tocsr()  # rows sorted by the random new labels
    if weights is None:
        _, pred = breadth_first_order(graph, int(perm[root]), directed=True, return_predecessors=True)
    else:
        _, pred = dijkstra(graph, directed=True, indices=int(perm[root]), return_predecessors=True)
    pred = np.asarray(pred, np.int64)[perm]  # indexed by old node, values new labels
    unreached = pred < 0
    unreached[root] = False
    if np.any(unreached):
        raise DisconnectedGraphError(
            f"{int(unreached.sum())} of {n} samples are unreachable from the root through {len(edges)} "
            f"edges; connect them with bridge_components() first")
    parent = np.where(pred >= 0, inv[np.maximum(pred, 0)], -1)
    parent[root] = -1
    return parent


# --- v. connection sampling ----------------------------------------------------------------------


def connection_sampling(samples: np.ndarray, parent: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every tree edge longer than 1 (b-weighted) into ``2^k`` equal edges, all <= 1.

    ``k = ceil(log2 length)``: the points of ``k`` levels of recursive midpoints, inserted as a
    straight chain parent -> ... -> child (they lie in the domain box and the lens disk, both
    convex). Returns ``(samples (n', n_d) float64, parent (n',) int64)``: the first n rows
    unchanged, inserted samples appended, edge by edge in child order.
    """
    samples = np.asarray(samples, np.float64)
    parent = np.asarray(parent, np.int64).copy()
    n = len(parent)
    child = np.flatnonzero(parent >= 0)
    k = _halvings(edge_lengths(samples, b, np.stack([child, parent[child]], axis=-1)))
    long = k > 0
    child, k = child[long], k[long]
    if child.size == 0:
        return samples, parent
    m = (1 << k) - 1  # inserted per edge
    start = n + np.concatenate([[0], np.cumsum(m)[:-1]])  # index of each chain's first sample
    edge = np.repeat(np.arange(child.size), m)  # which edge each inserted sample belongs to
    step = np.arange(edge.size) - (start[edge] - n) + 1  # 1..m along the chain, from the parent
    t = (step / (m[edge] + 1.0))[:, None]
    a, c = samples[parent[child[edge]]], samples[child[edge]]
    inserted = (1.0 - t) * a + t * c
    new_parent = np.where(step == 1, parent[child[edge]], n + np.arange(edge.size) - 1)
    parent[child] = start + m - 1  # the child hangs from its chain's last sample
    return np.concatenate([samples, inserted]), np.concatenate([parent, new_parent])


# --- vi. linearization ---------------------------------------------------------------------------


def linearize(samples: np.ndarray, parent: np.ndarray, seed: int = 0, farthest_first: bool = False) -> np.ndarray:
    """(n,) int64 depth-first pre-order of the tree, starting at the root (``parent == -1``).

    Children are visited in a seeded random order; with ``farthest_first``, the children of a
    node are taken greedily by how far their subtree's mean sample (b-unweighted domain units)
    is from the centroid of all samples visited so far (the node's pre-order prefix plus the
    subtrees of the siblings already taken), so the first part of the traversal spreads over
    the domain (progressive previews; paper §5.1 "Tree linearization"). Ties go to the random
    order.
    """
    parent = np.asarray(parent, np.int64)
    n = len(parent)
    root = _root_of(parent)
    rank = np.random.default_rng([seed, 2]).permutation(n).astype(np.float64)
    if farthest_first:
        rank = _farthest_first_rank(np.asarray(samples, np.float64), parent, root, rank)
    child = np.flatnonzero(parent >= 0)
    child = child[np.lexsort((rank[child], parent[child]))]  # siblings together, in visit order
    order = _depth_first(n, root, parent, child)
    if len(order) != n:
        raise ValueError(f"parent is not a tree: {n - len(order)} samples are not below the root (a cycle)")
    return order


def _depth_first(n: int, root: int, parent: np.ndarray, child: np.ndarray) -> np.ndarray:
    """Pre-order with siblings in the order of ``child`` (scipy's DFS follows CSR storage order)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import depth_first_order

    indptr = np.concatenate([[0], np.cumsum(np.bincount(parent[child], minlength=n))])
    graph = csr_matrix((np.ones(child.size), child, indptr), shape=(n, n))
    order = np.asarray(depth_first_order(graph, root, directed=True, return_predecessors=False), np.int64)
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(len(order))
    same = parent[child[1:]] == parent[child[:-1]]
    if len(order) == n and np.any(pos[child[1:]][same] < pos[child[:-1]][same]):
        raise RuntimeError("scipy depth_first_order no longer follows the stored child order")
    return order


def _farthest_first_rank(samples, parent, root, rank):
    """(n,) float64 sibling rank from the greedy farthest-first choice, top-down by depth."""
    n = len(parent)
    depth = tree_depths(parent)
    by_depth = np.argsort(depth, kind="stable")
    bounds = np.searchsorted(depth[by_depth], np.arange(depth.max() + 2))
    size = np.ones(n)
    total = samples.copy()  # subtree sums
    for level in range(int(depth.max()), 0, -1):
        nodes = by_depth[bounds[level] : bounds[level + 1]]
        np.add.at(size, parent[nodes], size[nodes])
        np.add.at(total, parent[nodes], total[nodes])
    mean = total / size[:, None]
    child = np.flatnonzero(parent >= 0)
    child = child[np.lexsort((rank[child], parent[child]))]
    count = np.bincount(parent[child], minlength=n)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    seen_sum = np.zeros_like(samples)  # samples visited up to and including each node
    seen_cnt = np.zeros(n)
    seen_sum[root], seen_cnt[root] = samples[root], 1.0
    out = rank.copy()
    for level in range(int(depth.max())):
        nodes = by_depth[bounds[level] : bounds[level + 1]]
        nodes = nodes[count[nodes] > 0]
        if nodes.size == 0:
            continue
        k = count[nodes]
        slot = np.arange(k.max())
        valid = slot[None, :] < k[:, None]
        kids = child[np.minimum(first[nodes][:, None] + slot[None, :], len(child) - 1)]
        p_sum, p_cnt = seen_sum[nodes].copy(), seen_cnt[nodes].copy()
        left = valid.copy()
        for step in range(k.max()):
            centroid = p_sum / p_cnt[:, None]
            d = np.linalg.norm(mean[kids] - centroid[:, None, :], axis=-1)
            d[~left] = -np.inf
            pick = np.argmax(d, axis=1)  # first maximum: ties keep the random order
            row = np.flatnonzero(left[np.arange(len(nodes)), pick])
            c = kids[row, pick[row]]
            out[c] = step
            seen_sum[c] = p_sum[row] + samples[c]
            seen_cnt[c] = p_cnt[row] + 1.0
            p_sum[row] += total[c]
            p_cnt[row] += size[c]
            left[row, pick[row]] = False
    return out


# --- vii. traversal stack ------------------------------------------------------------------------


def stack_ops(order: np.ndarray, parent: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Traversal-stack operations of a depth-first pre-order (:class:`~flowschema.plan.Plan` semantics).

    Step ``i`` produces sample ``order[i]`` (step 0 the root). Before step i, ``pops[i]`` entries
    are popped so that its parent is on top; after step i, the sample is pushed iff
    ``pushes[i]`` (it has children, which all come later in a pre-order). The stack before step
    i's pops therefore holds exactly the samples with children on the root path of
    ``order[i-1]``, so ``pops[i] = hc(order[i-1]) - depth(parent) - 1`` with
    ``hc(v) = depth(v) + has_children(v)``. Returns ``(pops (n,) int64, pushes (n,) uint8,
    max_depth)``, max_depth the most entries held at once (``max hc <= tree depth``): memory
    grows with the tree depth, not with n.
    """
    order = np.asarray(order, np.int64)
    parent = np.asarray(parent, np.int64)
    n = len(parent)
    if order.shape != (n,) or parent[order[0]] != -1:
        raise ValueError("order must list every sample once, starting at the root")
    depth = tree_depths(parent)
    has_children = np.zeros(n, bool)
    has_children[parent[parent >= 0]] = True
    hc = depth + has_children
    pops = np.zeros(n, np.int64)
    pops[1:] = hc[order[:-1]] - depth[parent[order[1:]]] - 1
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(n)
    if np.any(pops < 0) or np.any(pos[parent[order[1:]]] >= np.arange(1, n)):
        raise ValueError("order is not a depth-first pre-order of the tree (a parent comes after its child)")
    return pops, has_children[order].astype(np.uint8), int(hc.max(initial=0))


def replay_stack(pops: np.ndarray, pushes: np.ndarray, parent: np.ndarray, order: np.ndarray | None = None) -> bool:
    """Simulate the traversal stack: True iff every step finds its parent on top (and never underflows).

    ``parent`` in traversal order (a Plan's, step i produces sample i), or in any indexing with
    ``order`` (step i produces ``order[i]``). Step 0 must be the root with nothing popped.
    A plain Python loop: for tests and small plans.
    """
    n = len(pops)
    order = np.arange(n) if order is None else np.asarray(order)
    if n == 0 or parent[order[0]] != -1 or pops[0] != 0 or len(pushes) != n:
        return False
    stack: list[int] = []
    for i in range(n):
        node = int(order[i])
        for _ in range(int(pops[i])):
            if not stack:
                return False
            stack.pop()
        if i > 0 and (not stack or stack[-1] != int(parent[node])):
            return False
        if pushes[i]:
            stack.append(node)
    return True


def reorder(samples: np.ndarray, parent: np.ndarray, order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples and parents re-indexed into traversal order: row i is ``samples[order[i]]``.

    Returns ``(samples (n, n_d) float64, parent (n,) int64)`` with ``parent[0] = -1`` (the root)
    and ``parent[i] < i``.
    """
    order = np.asarray(order, np.int64)
    parent = np.asarray(parent, np.int64)
    new_index = np.empty(len(order), np.int64)
    new_index[order] = np.arange(len(order))
    old_parent = parent[order]
    new_parent = np.where(old_parent >= 0, new_index[np.maximum(old_parent, 0)], -1)
    return np.asarray(samples)[order], new_parent


def tree_depths(parent: np.ndarray) -> np.ndarray:
    """(n,) int64 edges from each sample up to the root (pointer jumping, O(n log depth))."""
    parent = np.asarray(parent, np.int64)
    n = len(parent)
    root = _root_of(parent)
    up = np.where(parent >= 0, parent, root)  # the root points at itself
    depth = (parent >= 0).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 1):
        if np.all(up == root):
            return depth
        depth = depth + depth[up]
        up = up[up]
    raise ValueError("parent is not a tree (it has a cycle)")


# --- the whole chain -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Traversal:
    """A sample tree in traversal order, ready for a :class:`~flowschema.plan.Plan`.

    ``samples`` (n_s, n_d) float64 (row 0 the root ``s = 0``), ``parent`` (n_s,) int32
    (``parent[0] = -1``, ``parent[i] < i``), ``stack_pops`` (n_s,) int32, ``stack_pushes``
    (n_s,) uint8; ``n_connection`` samples were added by connection sampling; ``seconds`` per
    stage (``graph``, ``tree``, ``connection``, ``linearize``, ``stack``); ``grid_index``
    (n_s,) int64: the row of each sample in the input samples, -1 for connection samples.
    """

    samples: np.ndarray
    parent: np.ndarray
    stack_pops: np.ndarray
    stack_pushes: np.ndarray
    max_stack_depth: int
    tree_depth: int
    n_connection: int
    seconds: dict[str, float] = field(default_factory=dict)
    grid_index: np.ndarray | None = None


def build_traversal(samples: np.ndarray, b: np.ndarray, seed: int = 0, farthest_first: bool = False,
                    radius: float | None = None, insert_cost: float = INSERT_COST) -> Traversal:
    """Steps iii-vii for ``samples`` (row 0 the root ``s = 0``): graph of ``radius`` (default
    :func:`graph_radius`), bridged where it falls apart;
    shortest-path tree with edge weight ``warps + insert_cost * (warps - 1)`` (:func:`edge_warps`);
    connection sampling; pre-order; stack operations.

    Measured on CMJ grids of ~25k-100k samples: at radius 2, connection sampling adds ~0.9 n_s
    samples with the default ``insert_cost`` in 2-D and 3-D; radius 1.5 adds ~0.85 (2-D) / ~0.67
    (3-D) for a ~1.35x deeper tree; ``insert_cost = 4`` at radius 2 adds ~0.55 n_s in 3-D (~0.83
    in 2-D) for a ~1.6x (~1.1x) deeper tree; radius 1 (plus bridges) adds the fewest (~0.65 n_s
    in 2-D, ~0.19 in 3-D) but its tree is 8-15x deeper.
    """
    samples = np.asarray(samples, np.float64)
    if len(samples) == 0 or np.any(samples[0] != 0.0):
        raise ValueError("samples[0] must be the root s = 0")
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    edges = distance_graph(samples, b, graph_radius(samples.shape[1]) if radius is None else radius)
    seconds["graph"], t = time.perf_counter() - t, time.perf_counter()
    warps = edge_warps(samples, b, edges)
    try:
        parent = shortest_path_tree(len(samples), edges, 0, seed, warps + insert_cost * (warps - 1.0))
    except DisconnectedGraphError:  # rare at the default radius: bridge, search again
        edges = bridge_components(samples, b, edges)
        warps = edge_warps(samples, b, edges)
        parent = shortest_path_tree(len(samples), edges, 0, seed, warps + insert_cost * (warps - 1.0))
    seconds["tree"], t = time.perf_counter() - t, time.perf_counter()
    all_samples, parent = connection_sampling(samples, parent, b)
    seconds["connection"], t = time.perf_counter() - t, time.perf_counter()
    order = linearize(all_samples, parent, seed, farthest_first)
    all_samples, parent = reorder(all_samples, parent, order)
    seconds["linearize"], t = time.perf_counter() - t, time.perf_counter()
    pops, pushes, max_depth = stack_ops(np.arange(len(parent)), parent)
    seconds["stack"] = time.perf_counter() - t
    grid_index = np.where(order < len(samples), order, -1)
    return Traversal(all_samples, parent.astype(np.int32), pops.astype(np.int32), pushes, max_depth,
                     int(tree_depths(parent).max(initial=0)), len(all_samples) - len(samples), seconds, grid_index)


# --- helpers -------------------------------------------------------------------------------------


def _scaled(samples: np.ndarray, b: np.ndarray) -> np.ndarray:
    samples = np.asarray(samples, np.float64)
    samples = samples.reshape(len(samples), -1)
    b = np.asarray(b, np.float64).reshape(-1)
    if b.shape != (samples.shape[1],):
        raise ValueError(f"b has {b.size} entries, samples have {samples.shape[1]} dimensions")
    return samples * b


def _halvings(length: np.ndarray) -> np.ndarray:
    """(m,) int64 ``k`` with ``length / 2^k <= 1`` (smallest; 0 for length <= 1)."""
    length = np.asarray(length, np.float64)
    k = np.zeros(length.shape, np.int64)
    long = length > 1.0
    k[long] = np.ceil(np.log2(length[long])).astype(np.int64)
    k[long & (length / 2.0**k > 1.0)] += 1  # log2 rounding
    return k


def _components(n: int, edges: np.ndarray) -> tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    return int(n_comp), label


def _root_of(parent: np.ndarray) -> int:
    roots = np.flatnonzero(parent < 0)
    if roots.size != 1:
        raise ValueError(f"a tree has exactly one root (parent == -1), found {roots.size}")
    if np.any(parent >= len(parent)):
        raise ValueError("parent indices out of range")
    return int(roots[0])
