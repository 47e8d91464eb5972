"""Anti-aliased root LDI texels from sub-pixel rays (past the paper's §6.4 limitation).

The paper's LDI holds one visibility sample per pixel, so in-focus silhouettes are jagged and
every warped copy of a silhouette is hard-edged. Here each pixel casts ``spp`` pinhole
rays (one centred Sobol' pattern over the pixel square, the same in every pixel:
:func:`subpixel_offsets`) and
finds every surface along each (:meth:`planner.raytrace.RayScene.all_hits`). The hits of one
pixel are grouped into *surfaces*: the key of a hit is ``(object id, n)`` with n the number of
earlier hits of the same object on the same sub-ray (a closed object's front and back are two
surfaces). A surface becomes one LDI texel of the pixel:

- **coverage** alpha in (0, 1], *conditional* on the surfaces in front: of the pixel's sub-rays
  that no surface in front of it stops, the fraction that it stops (all of them when none is
  left: a hidden surface covers the fraction of the pixel its sub-rays do). The executors'
  front-to-back composite ``sum_j alpha_j c_j prod_{i<j} (1 - alpha_i)`` is then exactly the box
  filter of the sub-rays' first hits at the root sample. (Plain coverage would composite the
  back face of a closed object at its silhouette, hit by the same sub-rays as its front, a
  second time.) A surface that only sub-rays already stopped in front reach, in a pixel some
  sub-ray passes, is dropped;
- **box-filtered** shading channels (colour, albedo, irradiance, visibility): the mean over the
  hits of its sub-rays;
- **geometry** (depth, position, normal, triangle, barycentrics) and light visibility on the
  pixel-*centre* ray where it crosses the triangle that the surface's sub-ray nearest the
  centre hit (float64 Möller–Trumbore, :meth:`planner.raytrace.RayScene.refine`), so the root
  flow lands on the pixel centre as in the paper's LDI; where the centre ray misses that
  triangle (the surface ends inside the pixel), that sub-ray's own hit. (Extrapolating the
  triangle's plane to the centre ray instead puts points off the surface, and on Bouncing Cubes
  128² the shadow flow of such points on grazing back faces moved 25 px at a pilot.)

Surfaces are ordered front to back by their nearest hit and the first ``max_layers`` kept. The
executors composite a pixel's layers front to back with alpha = coverage (:mod:`gpu.cpu`), so a
partly covered silhouette texel blends with what lies behind it.

Measured (2 cores shared with other jobs, CPU executor, SSIM / PSNR against ``minwarp reference``
at 64 spp, lit 128², the default tolerance; December 2026):

=====================================  ==================  =========================  ===========================
shot                                   ``--ldi-spp 1``     ``4``, per-pixel random     ``4``, :func:`subpixel_offsets`
=====================================  ==================  =========================  ===========================
Bouncing Cubes, mb + soft shadows      .9725 / 30.60 dB    .9738 / 31.52 dB           .9735 / 31.57 dB
Dancing Dummies, mb                    .9412 / 27.32 dB    .9775 / 32.44 dB           .9818 / 33.72 dB
Garden, dof                            .9635 / 31.91 dB    .9702 / 34.47 dB           .9784 / 36.04 dB
Space Station, mb + dof                .9838 / 32.63 dB    .9812 / 32.34 dB           .9830 / 32.65 dB
Vehicle, soft shadows                  .9815 / 33.05 dB    .9764 / 34.74 dB           .9769 / 35.24 dB (16 rays: .9836 / 37.11)
=====================================  ==================  =========================  ===========================

(The random pattern was a per-pixel Latin hypercube; with it 2 rays scored below 1 on every shot.)
The default stays 1 (``tools.cli.DEFAULT_LDI_SPP``) for cost, not accuracy: the shading stage
costs spp + 1 shaded hits per texel (1.2-1.9 s against 0.05-0.36 s at 1 ray on these shots under
load), and partly covered silhouette texels need the surfaces behind them, so shots that need no
back layers keep them (Vehicle: 4 layers instead of 1), which multiplies the replay of soft-shadow
shots. On DOF / motion-blur shots ``--ldi-spp 4`` is the better setting (Garden +4.1 dB, Dancing
Dummies +6.4 dB). Earlier (random pattern) StandardShaderBall, albedo 256², f/2.8, scored .9886 at
1 ray and .9867 at 4, a real scene with up to 15 surfaces per ray under a >= 8 px blur; not re-measured
with this pattern.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.raytrace import Hits, RayScene

#: largest relative depth change allowed when a surface is re-intersected on the centre ray
MAX_PLANE_STEP = 0.05
#: barycentric slack of "the centre ray crosses the triangle" (edges shared with a neighbour)
BARY_TOLERANCE = 1e-6


@dataclass
class Surfaces:
    """The kept surfaces of all pixels (m of them), and the sub-ray hits that make them (e).

    pixel, layer: (m,) int64 flat pixel and LDI layer; alpha (m,) float64 coverage;
    centre: (m,) :class:`Hits` on the pixel-centre ray (geometry); entry_surface (e,) int64
    the surface of every sub-ray hit; entry_ray (e,) int64 the sub-ray (pixel * spp + j);
    entry_hits: (e,) :class:`Hits` of the sub-rays.
    """

    pixel: np.ndarray
    layer: np.ndarray
    alpha: np.ndarray
    centre: Hits
    entry_surface: np.ndarray
    entry_ray: np.ndarray
    entry_hits: Hits
    entry_origin: np.ndarray | None = None  # (e, 3) float64 world origin of each hit's sub-ray
    entry_dir: np.ndarray | None = None  # (e, 3) float64 unit world direction of each hit's sub-ray
    centre_origin: np.ndarray | None = None  # (m, 3) float64 the ray of each surface's geometry ``centre``
    centre_dir: np.ndarray | None = None  # (m, 3) float64

    @property
    def n_layers(self) -> int:
        return int(self.layer.max(initial=-1)) + 1


def subpixel_offsets(spp: int) -> np.ndarray:
    """(spp, 2) float64 offsets in [0, 1)^2 from a pixel's corner, the same for every pixel: the
    first ``spp`` points of the unscrambled 2-D Sobol' sequence (for ``spp`` a power of two a
    (0, m, 2)-net: one point in every elementary interval of area 1/spp, so N-rooks in x and y),
    shifted (mod 1) so their mean is the pixel centre. One point is the centre ray itself.

    Why one pattern for all pixels, not a per-pixel random one: a texel's colour is then a fixed
    box-like filter of the pixel, not a noisy estimate of it; noise in the root is copied into
    every warped sample and survives aggregation wherever the blur is small. Measured against the
    64-spp reference, lit 128², 4 rays (per-pixel Latin hypercube -> this pattern): Dancing
    Dummies .9775 -> .9818 SSIM, Garden .9702 -> .9784, Space Station .9812 -> .9830, Vehicle
    .9764 -> .9769; 2 rays were worse than 1 on every shot with the random pattern."""
    from scipy.stats import qmc

    n = 1 << int(np.ceil(np.log2(max(1, spp))))
    pts = qmc.Sobol(2, scramble=False).random(n)[:spp]
    return (pts + (0.5 - pts.mean(axis=0))) % 1.0


def cluster_surfaces(rs: RayScene, cam, object_ids: np.ndarray, spp: int, max_layers: int) -> Surfaces:
    """Cast ``spp`` sub-rays per pixel of ``cam`` (a :class:`planner.camera.ThinLensCamera`)
    through ``rs`` and group their hits into at most ``max_layers`` surfaces per pixel (module
    docstring). ``object_ids`` (n_items,) int: the object id of every snapshot item."""
    n_px = cam.width * cam.height
    xc, yc = cam.pixel_centres()
    off = np.broadcast_to(subpixel_offsets(spp), (n_px, spp, 2))
    sx = (np.floor(xc)[:, None] + off[..., 0]).ravel()
    sy = (np.floor(yc)[:, None] + off[..., 1]).ravel()
    origins, dirs = cam.world_rays(sx, sy)
    # a sub-ray can meet more surfaces than the budget before the pixel's nearest ones are all found
    hits = rs.all_hits(origins, dirs, max_layers + 2, cam.clip_distances(dirs))
    if not hits:
        return _no_surfaces()
    ray = np.concatenate([np.nonzero(h.hit)[0] for h in hits]).astype(np.int64)
    obj_layers = [np.where(h.hit, object_ids[np.maximum(h.item, 0)], -1) for h in hits]
    occ = []  # earlier hits of the same object on the same sub-ray
    for j, o in enumerate(obj_layers):
        n = np.zeros(o.shape, np.int64)
        for prev in obj_layers[:j]:
            n += prev == o
        occ.append(n[o >= 0])
    occ_a = np.concatenate(occ)
    obj = np.concatenate([o[o >= 0] for o in obj_layers]).astype(np.int64)
    t = np.concatenate([h.t[h.hit] for h in hits])
    entry = Hits(t, np.concatenate([h.item[h.hit] for h in hits]), np.concatenate([h.prim[h.hit] for h in hits]),
                 np.concatenate([h.bary[h.hit] for h in hits]))
    pixel = ray // spp
    key = obj * (len(hits) + 1) + occ_a
    # surfaces: unique (pixel, key); order them per pixel by their nearest hit
    order = np.lexsort((t, key, pixel))
    p_s, k_s = pixel[order], key[order]
    first = np.ones(order.size, bool)
    first[1:] = (p_s[1:] != p_s[:-1]) | (k_s[1:] != k_s[:-1])
    group_sorted = np.cumsum(first) - 1
    group = np.empty_like(group_sorted)
    group[order] = group_sorted
    g_pixel = p_s[first]
    g_tmin = t[order][first]
    g_count = np.bincount(group, minlength=g_pixel.size)
    rank_order = np.lexsort((g_tmin, g_pixel))
    pix_sorted = g_pixel[rank_order]
    start = np.ones(pix_sorted.size, bool)
    start[1:] = pix_sorted[1:] != pix_sorted[:-1]
    first_idx = np.maximum.accumulate(np.where(start, np.arange(pix_sorted.size), 0))
    g_rank = np.empty(g_pixel.size, np.int64)
    g_rank[rank_order] = np.arange(pix_sorted.size) - first_idx
    alpha, hidden = _conditional_coverage(pixel, ray, group, g_pixel, g_rank, g_count, n_px, spp)
    g_rank = _without(hidden, g_pixel, g_rank, n_px)
    keep = ~hidden & (g_rank < max_layers)
    new_id = np.full(g_pixel.size, -1, np.int64)
    new_id[keep] = np.arange(int(keep.sum()))
    # representative: the sub-ray of each surface nearest the pixel centre
    d2 = ((off[..., 0] - 0.5) ** 2 + (off[..., 1] - 0.5) ** 2).ravel()[ray]
    rep_order = np.lexsort((d2, group))
    rep = rep_order[np.r_[True, group[rep_order][1:] != group[rep_order][:-1]]]  # one entry per group
    rep = rep[keep[group[rep]]]
    rep = rep[np.argsort(new_id[group[rep]])]
    centre, c_origin, c_dir = _on_centre_ray(rs, cam, xc, yc, pixel[rep], entry, rep, origins[ray[rep]],
                                             dirs[ray[rep]])
    e_keep = keep[group]
    return Surfaces(
        pixel=g_pixel[keep], layer=g_rank[keep], alpha=alpha[keep], centre=centre,
        entry_surface=new_id[group[e_keep]], entry_ray=ray[e_keep],
        entry_hits=Hits(entry.t[e_keep], entry.item[e_keep], entry.prim[e_keep], entry.bary[e_keep]),
        entry_origin=origins[ray[e_keep]], entry_dir=dirs[ray[e_keep]], centre_origin=c_origin, centre_dir=c_dir,
    )


def _conditional_coverage(pixel, ray, group, g_pixel, g_rank, g_count, n_px: int, spp: int):
    """(alpha (g,) float64, hidden (g,) bool) of every surface (module docstring): the fraction of
    the pixel's sub-rays not stopped by a surface in front that this one stops; a surface that
    only sub-rays stopped in front of it reach, in a pixel that some sub-ray passes, is hidden."""
    n_rank = int(g_rank.max(initial=0)) + 1
    first_rank = np.full(n_px * spp, n_rank, np.int64)
    np.minimum.at(first_rank, ray, g_rank[group])
    stopped = first_rank < n_rank
    first = np.zeros((n_px, n_rank), np.int64)  # sub-rays whose first surface is (pixel, rank)
    np.add.at(first, (np.nonzero(stopped)[0] // spp, first_rank[stopped]), 1)
    before = np.cumsum(first, axis=1) - first
    f, b = first[g_pixel, g_rank], before[g_pixel, g_rank]
    left = spp - b
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(left > 0, f / np.maximum(left, 1), g_count / float(spp))
    return alpha, (left > 0) & (f == 0)


def _without(dropped, g_pixel, g_rank, n_px: int):
    """Ranks of the surfaces once the ``dropped`` ones are taken out of their pixels' order."""
    n_rank = int(g_rank.max(initial=0)) + 1
    d = np.zeros((n_px, n_rank), np.int64)
    d[g_pixel[dropped], g_rank[dropped]] = 1
    return g_rank - (np.cumsum(d, axis=1) - d)[g_pixel, g_rank]


def _on_centre_ray(rs: RayScene, cam, xc, yc, pixel, entry: Hits, rep, origins, dirs):
    """Geometry of the surfaces whose representative hits are entries ``rep`` (module docstring):
    (Hits, ray origins (m, 3), ray directions (m, 3)), on the pixel-centre ray where it crosses
    the representative's triangle, else the representative sub-ray's own hit."""
    o, d = cam.world_rays(xc[pixel], yc[pixel])
    item, prim, t_sub = entry.item[rep], entry.prim[rep], entry.t[rep]
    t, bary = rs.refine(o, d, item, prim) if rep.size else (np.zeros(0), np.zeros((0, 2)))
    u, v = bary[:, 0], bary[:, 1]
    tol = BARY_TOLERANCE
    ok = (np.isfinite(t) & (np.abs(t - t_sub) <= MAX_PLANE_STEP * np.abs(t_sub))
          & (u >= -tol) & (v >= -tol) & (u + v <= 1.0 + tol))
    t = np.where(ok, t, t_sub)
    bary = np.where(ok[:, None], bary, entry.bary[rep])
    return Hits(t, item, prim, bary), np.where(ok[:, None], o, origins), np.where(ok[:, None], d, dirs)


def _no_surfaces() -> Surfaces:
    z = np.zeros(0, np.int64)
    empty = Hits(np.zeros(0), np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 2)))
    e3 = np.zeros((0, 3))
    return Surfaces(z, z, np.zeros(0), empty, z, z, empty, e3, e3, e3, e3)
