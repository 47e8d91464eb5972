"""Hand-made Ldi / FlowModel / Plan builders shared by the executor tests (CPU and GL)."""

from __future__ import annotations

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import OutputSpec, Plan
from usd_plugin.snapshot import CameraState


def make_ldi(color, depth, albedo=None, irradiance=None, visibility=None, shading="albedo", kinds=()):
    color = np.asarray(color, np.float32)
    depth = np.asarray(depth, np.float32)
    n_layers, h, w = depth.shape
    cov = np.isfinite(depth)
    n_l = len(kinds)
    zeros = lambda *s: np.zeros(s, np.float32)  # noqa: E731
    return Ldi(
        color=np.where(cov[..., None], color, 0).astype(np.float32), depth=depth,
        position=zeros(n_layers, h, w, 3), normal=zeros(n_layers, h, w, 3),
        albedo=(color if albedo is None else np.asarray(albedo, np.float32)),
        object_id=np.where(cov, 0, -1).astype(np.int32), prim_id=np.where(cov, 0, -1).astype(np.int32),
        bary=zeros(n_layers, h, w, 2),
        irradiance=zeros(n_layers, h, w, n_l, 3) if irradiance is None else np.asarray(irradiance, np.float32),
        visibility=zeros(n_layers, h, w, n_l) if visibility is None else np.asarray(visibility, np.float32),
        camera=CameraState("/World/Camera", np.eye(4), 5.0, 3.6, 3.6), time=0.0, frame=0.0,
        light_paths=tuple(f"/World/Light{i}" for i in range(n_l)), light_kinds=tuple(kinds), shading=shading,
    )


def pixel_root(depth):
    """(F, H, W, 3) root flow: pixel centres and depth (0 where empty)."""
    n_f, h, w = depth.shape
    yy, xx = np.mgrid[0:h, 0:w]
    root = np.stack(np.broadcast_arrays(xx + 0.5, yy + 0.5, depth), axis=-1).astype(np.float32)
    return np.where(np.isfinite(depth)[..., None], root, 0).astype(np.float32)


def linear_flow(domain, depth, per_dim, sources=()):
    """Flow = root + sum_d s_d * per_dim[d] (F, H, W, 3) offsets: pilots 0 and the unit vectors, so
    the cardinal interpolant (RBF + affine terms) is exactly linear."""
    n_d = domain.n_d
    pilots = np.concatenate([np.zeros((1, n_d)), np.eye(n_d)])
    valid = np.isfinite(depth)
    weights = np.zeros(depth.shape + (n_d + 1, 3), np.float32)
    for d, off in enumerate(per_dim):
        weights[..., d + 1, :] = np.where(valid[..., None], off, 0)
    return FlowModel(domain=domain, pilots=pilots, root=pixel_root(depth), weights=weights, valid=valid,
                     kernel_scale=2.0 * n_d, layer_sources=tuple(sources))


def stack_ops(parent):
    """Plan stack ops of a pre-order traversal (as planner.tree.stack_ops)."""
    parent = np.asarray(parent, np.int64)
    n = len(parent)
    depth = np.zeros(n, np.int64)
    for i in range(1, n):
        depth[i] = depth[parent[i]] + 1
    has_children = np.zeros(n, bool)
    has_children[parent[parent >= 0]] = True
    hc = depth + has_children
    pops = np.zeros(n, np.int64)
    pops[1:] = hc[:-1] - depth[parent[1:]] - 1
    return pops.astype(np.int32), has_children.astype(np.uint8)


def make_plan(domain, samples, parent, weights=None, names=("beauty",), tile_size=16, clusters=None,
              updates=None, p=1.0):
    samples = np.asarray(samples, np.float64).reshape(len(parent), domain.n_d)
    n_s = len(parent)
    a = np.full((n_s, 1), 1.0 / n_s) if weights is None else np.asarray(weights, np.float64)
    indptr, indices, values = [0], [], []
    for i in range(n_s):
        for o in range(a.shape[1]):
            if np.any(a[i, o] != 0):
                indices.append(o)
                values.append(a[i, o])
        indptr.append(len(indices))
    pops, pushes = stack_ops(parent)
    clusters = np.zeros((0, 0), np.int32) if clusters is None else np.asarray(clusters, np.int32)  # no tiling
    updates = np.zeros((n_s, 0), np.uint8) if updates is None else np.asarray(updates, np.uint8)
    return Plan(
        domain=domain, p=p, b=np.ones(domain.n_d), samples=samples, parent=np.asarray(parent, np.int32),
        stack_pops=pops, stack_pushes=pushes, tile_size=tile_size, tile_clusters=clusters,
        cluster_bounds=np.zeros((updates.shape[1], domain.n_d)), cluster_updates=updates,
        aggregation=(np.asarray(indptr, np.int64), np.asarray(indices, np.int64), np.asarray(values, np.float64)),
        outputs=tuple(OutputSpec(n, "single") for n in names),
    )


def chain_plan(domain, samples, **kw):
    n = len(samples)
    return make_plan(domain, samples, np.arange(-1, n - 1), **kw)


def square_scene(h=48, w=48, box=(16, 32, 12, 28), seed=0):
    """Two-layer LDI: a square (depth 5) over a background plane (depth 10); layer 1 holds the
    background behind the square only (the LDI's own, unsorted layout)."""
    rng = np.random.default_rng(seed)
    y0, y1, x0, x1 = box
    bg = rng.random((h, w, 3)).astype(np.float32)
    fg = (0.5 + 0.5 * rng.random((h, w, 3))).astype(np.float32) * np.array([1, 0.2, 0.2], np.float32)
    inside = np.zeros((h, w), bool)
    inside[y0:y1, x0:x1] = True
    depth = np.full((2, h, w), np.inf, np.float32)
    depth[0] = np.where(inside, 5.0, 10.0)
    depth[1][inside] = 10.0
    color = np.zeros((2, h, w, 3), np.float32)
    color[0] = np.where(inside[..., None], fg, bg)
    color[1] = bg
    return make_ldi(color, depth), inside, bg, fg


def environment_scene(h=12, w=40, n=8):
    """Two squares (8 px wide, depth 5) moving +1 px per sample: the left one over empty space
    (its root rays pass it and escape to the environment), the right one in front of a second
    square (depth 7, moving with it) on a static plane (depth 9) that the LDI does not hold
    behind them (both layers covered: those rays do not escape). ``(ldi, flow, plan, x0, x1)``
    with x0, x1 the squares' left edges."""
    depth = np.full((2, h, w), np.inf, np.float32)
    color = np.zeros((2, h, w, 3), np.float32)
    x0, x1 = 4, 24
    red, green, blue = (0.9, 0.2, 0.1), (0.1, 0.8, 0.2), (0.1, 0.3, 0.8)
    depth[0, :, x0:x0 + 8] = 5.0
    color[0, :, x0:x0 + 8] = red
    depth[0, :, x1:] = 9.0
    color[0, :, x1:] = blue
    depth[0, :, x1:x1 + 8] = 5.0
    color[0, :, x1:x1 + 8] = red
    depth[1, :, x1:x1 + 8] = 7.0
    color[1, :, x1:x1 + 8] = green
    move = np.zeros((2, h, w, 3), np.float32)
    move[..., 0] = np.where(depth < 9.0, 8.0, 0.0)  # the squares: +1 px per 1/8 of time
    flow = linear_flow(TIME, depth, [move])
    plan = chain_plan(TIME, np.arange(n) / 8.0)
    return make_ldi(color, depth), flow, plan, x0, x1



def shadow_slide_scene(h=8, w=32, n=5):
    """A shadow edge (x = 12) sliding 1 px per 1/8 of light_u over a static lit plane (disk light:
    elliptical sampling weights): (ldi, flow, plan) with flow layers surface:0 and shadow:0:0."""
    depth = np.full((1, h, w), 6.0, np.float32)
    xx = np.broadcast_to(np.arange(w), (h, w))
    vis = (xx >= 12).astype(np.float32)[None, ..., None]
    e = np.full((1, h, w, 1, 3), 2.0, np.float32)
    albedo = np.full((1, h, w, 3), 0.5, np.float32)
    color = (albedo / np.pi * e[..., 0, :] * vis).astype(np.float32)
    ldi = make_ldi(color, depth, albedo, e, vis, shading="lit", kinds=("disk",))
    dom = SampleDomain(("light_u",))
    off = np.zeros((2, h, w, 3), np.float32)
    off[1, ..., 0] = 8.0  # the shadow slides; the surface stays
    flow = linear_flow(dom, np.concatenate([depth, depth]), [off], sources=("surface:0", "shadow:0:0"))
    return ldi, flow, chain_plan(dom, np.arange(n) / 8.0)



def three_cluster_plan(n=6):
    """A time chain over 4 x 4 tiles of 16 px (a 64 x 64 image): the top-left 2 x 2 tiles are
    cluster 0 (updates every step), the third column is skipped (-1), the right column cluster 1
    (never updates), the bottom-left cluster 2 (updates every other step)."""
    clusters = np.array([[0, 0, -1, 1], [0, 0, -1, 1], [2, 2, -1, 1], [2, 2, -1, 1]])
    updates = np.zeros((n, 3), np.uint8)
    updates[:, 0] = 1
    updates[::2, 2] = 1
    return chain_plan(TIME, np.arange(n) / 8.0, tile_size=16, clusters=clusters, updates=updates)


TIME = SampleDomain(("time",))
LENS = SampleDomain(("lens_u", "lens_v"))


def rgb_weight_scene():
    """A translating 16 x 24 image over 8 time samples aggregated into two outputs with random RGB
    weights (some zero): (ldi, flow, plan, weights (n, 2, 3))."""
    h, w, n = 16, 24, 8
    rng = np.random.default_rng(4)
    color = rng.random((1, h, w, 3)).astype(np.float32)
    depth = np.full((1, h, w), 6.0, np.float32)
    off = np.zeros((1, h, w, 3), np.float32)
    off[..., 0] = 8.0
    flow = linear_flow(TIME, depth, [off])
    a = rng.random((n, 2, 3))
    a[rng.random((n, 2)) < 0.3] = 0.0
    a /= a.sum(axis=0, keepdims=True)
    plan = chain_plan(TIME, np.arange(n) / 8.0, weights=a, names=("first", "second"))
    return make_ldi(color, depth), flow, plan, a
