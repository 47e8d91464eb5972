"""Sample tree and traversal (paper §5.1 steps iii-vii): graph, shortest-path tree, connection
sampling, depth-first linearization and the traversal stack."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flowschema.domain import DIMENSION_NAMES, SampleDomain
from planner.sampling import VIEW_DIMENSIONS, grid_cells, sample_grid
from planner.tree import (
    LENGTH_TOLERANCE,
    DisconnectedGraphError,
    bridge_components,
    build_traversal,
    connection_sampling,
    distance_graph,
    edge_lengths,
    edge_warps,
    linearize,
    reorder,
    replay_stack,
    shortest_path_tree,
    stack_ops,
    tree_depths,
)

MAX_GRID = 1500


@st.composite
def cases(draw):
    """(samples, b, domain): 1-4 dims drawn from the whole set (lens pairs, view dims ...), b in
    [1, 20] scaled down to at most MAX_GRID grid points."""
    names = draw(st.lists(st.sampled_from(DIMENSION_NAMES), min_size=1, max_size=4, unique=True))
    if draw(st.booleans()):  # often a lens pair
        names = list(dict.fromkeys(["lens_u", "lens_v"] + names))[:4]
    names = tuple(sorted(names, key=DIMENSION_NAMES.index))
    domain = SampleDomain(names)
    b = np.asarray(draw(st.lists(st.floats(1.0, 20.0), min_size=len(names), max_size=len(names))))
    while np.prod([c + (n in VIEW_DIMENSIONS) for c, n in zip(grid_cells(b, domain), names)]) > MAX_GRID:
        b = np.maximum(1.0, b * 0.8)
    return sample_grid(b, domain, draw(st.integers(0, 1000))), b, domain


def _edges_of(parent):
    child = np.flatnonzero(parent >= 0)
    return np.stack([child, parent[child]], axis=-1)


def _simulated_max_depth(pops, pushes):
    size = best = 0
    for pop, push in zip(pops, pushes):
        size += int(push) - int(pop)
        assert size >= 0
        best = max(best, size)
    return best


@settings(max_examples=40, deadline=None)
@given(cases(), st.integers(0, 2**31 - 1), st.booleans(), st.sampled_from([None, 1.0]))
def test_traversal_properties(case, seed, farthest_first, radius):
    """radius None: the plan's default graph; 1.0: the paper's graph, bridged (it falls apart)."""
    samples, b, _ = case
    tr = build_traversal(samples, b, seed, farthest_first, radius)
    n = len(tr.samples)
    # every tree edge moves each pixel at most p (b-weighted length <= 1) after connection sampling
    assert np.all(edge_lengths(tr.samples, b, _edges_of(tr.parent)) <= 1.0 + LENGTH_TOLERANCE)
    # rooted at s = 0, parents first, spanning every sample (inserted ones included)
    assert np.all(tr.samples[0] == 0.0) and tr.parent[0] == -1
    assert np.all(tr.parent[1:] >= 0) and np.all(tr.parent[1:] < np.arange(1, n))
    assert n == len(samples) + tr.n_connection
    grid = tr.grid_index >= 0  # every input sample once, connection samples marked -1
    assert np.array_equal(np.sort(tr.grid_index[grid]), np.arange(len(samples)))
    assert np.array_equal(tr.samples[grid], samples[tr.grid_index[grid]])
    # the stack gives every step its parent; its depth is what the replay holds
    assert replay_stack(tr.stack_pops, tr.stack_pushes, tr.parent)
    assert tr.max_stack_depth == _simulated_max_depth(tr.stack_pops, tr.stack_pushes)
    assert tr.max_stack_depth <= tr.tree_depth + 1
    assert tr.tree_depth == int(tree_depths(tr.parent).max())
    # push exactly the samples that have children
    has_children = np.zeros(n, bool)
    has_children[tr.parent[1:]] = True
    assert np.array_equal(tr.stack_pushes.astype(bool), has_children)
    assert tr.parent.dtype == np.int32 and tr.stack_pops.dtype == np.int32 and tr.stack_pushes.dtype == np.uint8


@settings(max_examples=15, deadline=None)
@given(cases(), st.integers(0, 2**31 - 2))
def test_same_seed_same_arrays(case, seed):
    samples, b, _ = case
    a, c = build_traversal(samples, b, seed), build_traversal(samples, b, seed)
    for name in ("samples", "parent", "stack_pops", "stack_pushes"):
        assert np.array_equal(getattr(a, name), getattr(c, name)), name


def test_other_seed_other_order():
    domain = SampleDomain(("lens_u", "lens_v"))
    b = np.array([8.0, 8.0])
    samples = sample_grid(b, domain, 0)
    a, c = build_traversal(samples, b, 1), build_traversal(samples, b, 2)
    assert not np.array_equal(a.samples, c.samples)
    # ... the tree alone, and the order alone, each change with the seed
    edges = bridge_components(samples, b, distance_graph(samples, b, 2.0))
    p1, p2 = (shortest_path_tree(len(samples), edges, 0, s) for s in (1, 2))
    assert not np.array_equal(p1, p2)
    assert not np.array_equal(linearize(samples, p1, 1), linearize(samples, p1, 2))


def test_distance_graph_finds_exactly_the_pairs_within_the_radius():
    rng = np.random.default_rng(0)
    samples = rng.uniform(-1, 1, (300, 3))
    b = np.array([3.0, 5.0, 2.0])
    edges = distance_graph(samples, b)
    d = np.linalg.norm((samples[:, None] - samples[None]) * b, axis=-1)  # brute force, small n
    i, j = np.nonzero(np.triu(d <= 1.0, 1))
    assert {tuple(e) for e in edges.tolist()} == set(zip(i.tolist(), j.tolist()))
    assert len(distance_graph(samples, b, radius=2.0)) > len(edges)


def test_bfs_tree_depth_is_the_graph_distance():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path

    rng = np.random.default_rng(1)
    samples = rng.uniform(-1, 1, (400, 2))
    b = np.array([6.0, 6.0])
    edges = bridge_components(samples, b, distance_graph(samples, b))
    n = len(samples)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    hops = shortest_path(graph, directed=False, unweighted=True, indices=0)
    parent = shortest_path_tree(n, edges, 0, seed=3)
    assert parent[0] == -1
    assert np.array_equal(tree_depths(parent), hops.astype(np.int64))
    # weighted: the tree path cost is the Dijkstra distance
    w = edge_warps(samples, b, edges)
    graph = coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n, n))
    cost = shortest_path(graph, directed=False, indices=0)
    parent = shortest_path_tree(n, edges, 0, seed=3, weights=w)
    warps = edge_warps(samples, b, _edges_of(parent))
    along = np.zeros(n)
    for v in linearize(samples, parent)[1:]:  # parents first
        along[v] = along[parent[v]] + warps[np.searchsorted(np.flatnonzero(parent >= 0), v)]
    np.testing.assert_allclose(along, cost)


def test_unreachable_samples_raise_and_bridges_connect_them_by_straight_chains():
    samples = np.array([[0.0, 0.0], [0.1, 0.0], [0.9, 0.0], [1.0, 0.0]])
    b = np.array([10.0, 10.0])
    edges = distance_graph(samples, b)  # two clusters 8 units apart
    with pytest.raises(DisconnectedGraphError, match="2 of 4 samples are unreachable"):
        shortest_path_tree(4, edges, 0)
    bridged = bridge_components(samples, b, edges)
    assert len(bridged) == len(edges) + 1 and tuple(sorted(bridged[-1])) == (1, 2)  # the shortest pair
    parent = shortest_path_tree(4, bridged, 0)
    more, more_parent = connection_sampling(samples, parent, b)
    assert len(more) == 4 + 7  # length 8: 2^3 edges of length 1, 7 inserted
    assert np.all(edge_lengths(more, b, _edges_of(more_parent)) <= 1.0 + LENGTH_TOLERANCE)
    chain = more[4:]
    np.testing.assert_allclose(chain[:, 1], 0.0)  # on the straight line from sample 1 to 2
    np.testing.assert_allclose(np.sort(chain[:, 0]), 0.1 + 0.1 * np.arange(1, 8))


def test_connection_sampling_inserts_recursive_midpoints():
    samples = np.array([[0.0], [0.25], [0.3]])
    parent = np.array([-1, 0, 0])
    b = np.array([10.0])  # edge 0-1 is 2.5 long: k = 2, 3 midpoints; edge 0-2 is 3.0: 3 midpoints
    more, more_parent = connection_sampling(samples, parent, b)
    assert len(more) == 9
    np.testing.assert_allclose(more[3:6, 0], [0.0625, 0.125, 0.1875])
    assert more_parent.tolist() == [-1, 5, 8, 0, 3, 4, 0, 6, 7]
    # an edge of exactly 1 stays
    same, same_parent = connection_sampling(np.array([[0.0], [0.1]]), np.array([-1, 0]), b)
    assert len(same) == 2 and same_parent.tolist() == [-1, 0]


def _tree(n, seed):
    rng = np.random.default_rng(seed)
    parent = np.full(n, -1)
    for v in range(1, n):
        parent[v] = rng.integers(0, v)
    perm = rng.permutation(n)  # not in parents-first order
    relabel = np.argsort(perm)
    shuffled = np.full(n, -1)
    shuffled[relabel[1:]] = relabel[parent[1:]]
    return rng.uniform(-1, 1, (n, 2)), shuffled


@pytest.mark.parametrize("seed", range(4))
def test_linearize_is_a_depth_first_preorder_and_stack_ops_replay(seed):
    samples, parent = _tree(200, seed)
    order = linearize(samples, parent, seed)
    root = int(np.flatnonzero(parent < 0)[0])
    assert order[0] == root and np.array_equal(np.sort(order), np.arange(200))
    pops, pushes, max_depth = stack_ops(order, parent)
    assert replay_stack(pops, pushes, parent, order)
    assert max_depth == _simulated_max_depth(pops, pushes) <= tree_depths(parent).max() + 1
    new_samples, new_parent = reorder(samples, parent, order)
    assert np.array_equal(new_samples, samples[order]) and new_parent[0] == -1
    assert np.all(new_parent[1:] < np.arange(1, 200))
    assert replay_stack(*stack_ops(np.arange(200), new_parent)[:2], new_parent)


def test_replay_detects_a_wrong_stack():
    parent = np.array([-1, 0, 1, 0])  # 0 -> 1 -> 2, 0 -> 3
    pops, pushes, depth = stack_ops(np.arange(4), parent)
    assert pops.tolist() == [0, 0, 0, 1] and pushes.tolist() == [1, 1, 0, 0] and depth == 2
    assert replay_stack(pops, pushes, parent)
    assert not replay_stack(np.array([0, 0, 0, 0]), pushes, parent)  # 3 would be warped from 1
    assert not replay_stack(np.array([0, 0, 0, 2]), pushes, parent)  # popped the root too
    assert not replay_stack(pops, np.array([1, 0, 0, 0]), parent)  # 1 was not kept for 2
    # a breadth-first order is not a pre-order: no stack replays it
    with pytest.raises(ValueError, match="pre-order"):
        stack_ops(np.array([0, 1, 3, 2]), parent)


def test_farthest_first_takes_the_farthest_subtree_from_the_visited_centroid():
    # root at 0 with three subtrees: means at x = 0.2, 1.0, -0.6
    samples = np.array([[0.0], [0.2], [1.0], [-0.5], [-0.7]])
    parent = np.array([-1, 0, 0, 0, 3])
    for seed in range(5):
        order = linearize(samples, parent, seed, farthest_first=True)
        # first the mean farthest from {0}: x = 1.0; then from the centroid 0.5 of {0, 1.0}:
        # -0.6 (1.1 away) before 0.2 (0.3 away)
        assert order.tolist() == [0, 2, 3, 4, 1]


def test_tree_depths_rejects_cycles_and_forests():
    with pytest.raises(ValueError):
        tree_depths(np.array([-1, 2, 1]))
    with pytest.raises(ValueError):
        tree_depths(np.array([-1, -1, 0]))


def test_two_hundred_thousand_samples_take_seconds_not_n_squared():
    import tracemalloc

    domain = SampleDomain(("light_u", "light_v"))
    b = np.array([224.0, 224.0])  # 448 x 448 = 200704 samples
    tracemalloc.start()
    start = time.perf_counter()
    samples = sample_grid(b, domain, 0)
    tr = build_traversal(samples, b, 0)
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(samples) == 200704
    assert elapsed < 15.0  # ~2 s on 2 cores; an n^2 pass would not finish
    assert peak < 2e9  # an n^2 float matrix would be 320 GB
    assert replay_stack(tr.stack_pops[:2000], tr.stack_pushes[:2000], tr.parent[:2000])
