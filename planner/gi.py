"""Path-traced diffuse global illumination, shaded once per LDI texel (paper §6.4, Table 3).

``--shading gi`` is ``lit`` (:mod:`planner.shading`: direct light as unshadowed irradiance
``E_l`` and visibility ``V_l`` per light, which the executors warp through the shadow flow)
plus the *indirect* radiance of the surface point, estimated with paths of ``bounces`` diffuse
bounces and next-event estimation at every path vertex:

    L_ind(x) = sum_{k=1..N} (prod_{j<k} a(y_j)) L_dir(y_k),   y_0 = x,

with ``a`` the albedo, ``y_{k+1}`` the hit of a cosine-weighted ray from ``y_k`` (pdf
``cos / pi``, so the Lambert BRDF ``a / pi`` times ``cos / pdf`` is ``a``), and ``L_dir(y)``
one sample of :func:`planner.shading.shade` at ``y``: one uniform point of every area light (its
sampling weight applied) with a shadow ray, a point / distant light with a shadow ray, a dome
light by one cosine-weighted ray that escapes (``a L_dome``). A bounce ray that escapes adds
nothing (the dome is counted by next-event estimation only); lights are not geometry, so a
bounce ray never hits one. Paths are not terminated early (no Russian roulette): the estimator is
a fixed-depth sum, deterministic per seed, and ``bounces = 0`` is ``lit`` exactly.

The indirect term is view-independent (diffuse) and is shaded once per texel with ``spp``
paths (first-bounce directions stratified on a jittered grid); the LDI stores it inside the
colour, ``C = a / pi sum_l E_l V_l + L_ind``, so the executors' ``C + a / pi sum_l E_l
(w_l V'_l - V_l)`` (:mod:`gpu.cpu`, ``shade.glsl``) adds it to every warped sample unchanged.
The ground truth (``minwarp reference --shading gi``) traces one such path per sample.

Units: world space, scene units; radiance linear RGB. Precision: float64; stored float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.lights import cosine_directions
from planner.raytrace import Hits, RayScene
from planner.shading import albedo_at, shade
from usd_plugin.errors import MinwarpError
from usd_plugin.snapshot import Light

#: random numbers per bounce: direction (2), area-light sample (2), dome ray (2)
DIMS_PER_BOUNCE = 6
#: path rows traced per batch (~1 KB of temporaries per row with a few lights)
PATH_BATCH = 1 << 17
#: offset of the GI random stream from the LDI seed, so that ``lit``'s dome rays stay identical
GI_STREAM = 0x6769


@dataclass(frozen=True)
class GiSettings:
    """``--bounces`` (indirect bounces N, 0 = lit) and ``--shading-spp`` (paths per LDI texel)."""

    bounces: int = 3
    #: 16, not more: on Garden 128² (dof, sphere light + dome) 64 paths per texel took 60.5 s of
    #: shading for SSIM .966 against the 256-spp ground truth, 16 took 7.4 s for .964 (bench gi)
    spp: int = 16

    def check(self) -> "GiSettings":
        if not (isinstance(self.bounces, (int, np.integer)) and 0 <= self.bounces <= 64):
            raise MinwarpError(f"--bounces {self.bounces}: must be an integer from 0 to 64")
        if not (isinstance(self.spp, (int, np.integer)) and 1 <= self.spp <= 1 << 16):
            raise MinwarpError(f"--shading-spp {self.spp}: must be an integer from 1 to 65536")
        return self


def facing_normal(normal: np.ndarray, incoming: np.ndarray) -> np.ndarray:
    """(n, 3) unit normals flipped to the side the ``incoming`` (n, 3) rays arrive from."""
    return normal * np.where(np.einsum("ij,ij->i", normal, incoming) > 0.0, -1.0, 1.0)[:, None]


def path_radiance(scene: RayScene, position: np.ndarray, normal: np.ndarray, view_dir: np.ndarray,
                  albedo: np.ndarray, lights: tuple[Light, ...], xi: np.ndarray) -> np.ndarray:
    """Indirect radiance towards ``-view_dir``: one path estimate per row (module docstring).

    position, normal, view_dir (towards the point): (m, 3) float64 world space; albedo (m, 3)
    linear; xi: (m, N, :data:`DIMS_PER_BOUNCE`) uniform [0, 1) numbers, N bounces. Returns
    (m, 3) float64 linear RGB radiance.
    """
    m, n_bounces = xi.shape[:2]
    out = np.zeros((m, 3))
    if m == 0 or n_bounces == 0 or not lights:
        return out
    dome = any(l.kind == "dome" for l in lights)
    rows = np.arange(m)
    x = np.asarray(position, np.float64)
    nf = facing_normal(np.asarray(normal, np.float64), view_dir)
    beta = np.asarray(albedo, np.float64).copy()
    for b in range(n_bounces):
        d = cosine_directions(nf, xi[rows, b, 0:2])
        origin = x + nf * scene.offset_at(x)[:, None]
        hits = scene.intersect(origin, d)
        keep = np.nonzero(hits.hit)[0]
        if keep.size == 0:
            break
        sub = Hits(hits.t[keep], hits.item[keep], hits.prim[keep], hits.bary[keep])
        rows, d, beta = rows[keep], d[keep], beta[keep]
        y, ny = scene.surface(sub, origin[keep], d)
        a = albedo_at(scene.snapshot, sub)
        light_uv = 2.0 * xi[rows, b, 2:4] - 1.0
        dome_xi = xi[rows, b, None, 4:6] if dome else None
        direct = shade(scene, y, ny, d, a, light_uv, dome_xi, lights).radiance("lit")
        out[rows] += beta * direct
        beta = beta * a
        x, nf = y, facing_normal(ny, d)
    return out


def texel_indirect(scene: RayScene, position: np.ndarray, normal: np.ndarray, view_dir: np.ndarray,
                   albedo: np.ndarray, lights: tuple[Light, ...], settings: GiSettings,
                   rng: np.random.Generator) -> np.ndarray:
    """(n, 3) float64 indirect radiance of n LDI texels: the mean of ``settings.spp`` paths each.

    The first bounce's directions of a texel are a jittered sqrt(spp) x sqrt(spp) grid (the
    rest of its spp, when spp is not a square, uniform); every other number is uniform from
    ``rng``, drawn batch by batch in texel order (deterministic per seed).
    """
    n = position.shape[0]
    k, nb = settings.spp, settings.bounces
    out = np.zeros((n, 3))
    if n == 0 or nb == 0 or not lights:
        return out
    per = max(1, PATH_BATCH // k)
    side = int(np.sqrt(k))
    gy, gx = np.divmod(np.arange(side * side), side)
    for s in range(0, n, per):
        e = min(n, s + per)
        xi = rng.random((e - s, k, nb, DIMS_PER_BOUNCE))
        xi[:, : side * side, 0, 0] = (gx + xi[:, : side * side, 0, 0]) / side
        xi[:, : side * side, 0, 1] = (gy + xi[:, : side * side, 0, 1]) / side
        rep = np.repeat(np.arange(s, e), k)
        radiance = path_radiance(scene, position[rep], normal[rep], view_dir[rep], albedo[rep], lights,
                                 xi.reshape(-1, nb, DIMS_PER_BOUNCE))
        out[s:e] = radiance.reshape(e - s, k, 3).mean(axis=1)
    return out
