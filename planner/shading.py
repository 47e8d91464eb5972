"""Lambert shading with ray-traced visibility, kept apart per light (paper §4.2.2, §6.4).

The radiance of a surface point is ``albedo / pi * sum_l E_l V_l``: ``E_l`` is light l's
unshadowed irradiance (linear RGB) and ``V_l`` in [0, 1] its visibility. The two are kept as
separate channels so that shadow flow can warp visibility on its own; the LDI render and the
ground-truth ray tracer both shade through :func:`shade`, so they agree by construction.
Mode ``albedo`` (no lights) makes radiance = albedo, for comparisons of geometry and camera alone.

At the root sample (``light_uv`` None) an area light's ``E_l`` is the irradiance of the *whole*
light (:func:`planner.lights.area_irradiance`), not of its centre: the executors keep ``E_l``
fixed and move only visibility over the light samples (the paper's decoupling of shading from
visibility, §6.4), so the mean of their samples is ``E_l * mean(w_l V'_l)``, exact where
nothing occludes. With the centre's irradiance a face that the light's centre does not reach
but the rest of the light does (Bouncing Cubes: the pink cube's front face, 5 cm in front of
the softbox centre) has ``E_l = 0`` and stays black in every warped sample. ``V_l`` stays the
centre's visibility where the centre lights the point (the occluders of shadow flow are seen
from the centre); where it does not, it is the visibility of the lit part's centroid.

Precision: float64 throughout; results are stored float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner import lights as lightlib
from planner.raytrace import Hits, RayScene
from usd_plugin.snapshot import Light, SceneSnapshot, Texture

SHADING_MODES = ("lit", "albedo", "gi")


@dataclass
class Shading:
    """Shading channels of n surface points.

    albedo: (n, 3) linear RGB; irradiance: (n, n_lights, 3) unshadowed, per light;
    visibility: (n, n_lights) in [0, 1]; weight: (n, n_lights) the light sample's sampling
    weight (disk-mapped lights, :func:`planner.lights.elliptical_weight`; 1 for the root sample).
    """

    albedo: np.ndarray
    irradiance: np.ndarray
    visibility: np.ndarray
    weight: np.ndarray | None = None

    def radiance(self, mode: str = "lit") -> np.ndarray:
        """(n, 3) float64 outgoing radiance (Lambert), or the albedo in mode ``albedo``."""
        if mode == "albedo":
            return np.asarray(self.albedo, np.float64)
        vis = self.visibility if self.weight is None else self.visibility * self.weight
        e = np.einsum("nlc,nl->nc", self.irradiance, vis)
        return self.albedo * e / np.pi


def shaded_lights(snapshot: SceneSnapshot) -> tuple[Light, ...]:
    """The lights that shading uses, in snapshot order (one irradiance/visibility channel each).

    A stage without any light gets :func:`default_lights` (as usdview lights such a stage), so
    ``lit`` never means black.
    """
    lights = tuple(l for l in snapshot.lights if np.any(np.asarray(l.radiance) > 0.0))
    return lights or default_lights(snapshot)


def default_lights(snapshot: SceneSnapshot) -> tuple[Light, ...]:
    """A key light from above and in front (fixed in world space: it does not follow a moving
    camera) with irradiance 2, plus a dome of radiance 0.1 (both white, linear)."""
    up = np.array([0.0, 0.0, 1.0]) if snapshot.up_axis.upper() == "Z" else np.array([0.0, 1.0, 0.0])
    front = np.array([0.0, -1.0, 0.0]) if snapshot.up_axis.upper() == "Z" else np.array([0.0, 0.0, 1.0])
    side = np.cross(up, front)
    towards = 2.0 * up + 1.0 * front + 0.5 * side
    z = towards / np.linalg.norm(towards)  # a distant light shines along its -Z
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, np.cross(z, x), z
    return (
        Light("<default key light>", "distant", np.full(3, 2.0), m),
        Light("<default dome light>", "dome", np.full(3, 0.1), np.eye(4)),
    )


def area_lights(snapshot: SceneSnapshot) -> tuple[Light, ...]:
    """Lights with extent, sampled by the light dimensions (soft shadows)."""
    return tuple(l for l in shaded_lights(snapshot) if l.kind != "dome" and l.is_area)


def albedo_at(snapshot: SceneSnapshot, hits: Hits) -> np.ndarray:
    """(n, 3) float64 linear albedo of hit points (corner colours or texture); 0 for misses."""
    out = np.zeros((hits.item.shape[0], 3))
    for i in np.unique(hits.item[hits.item >= 0]):
        sel = np.nonzero(hits.item == i)[0]
        m = snapshot.meshes[i]
        prim = hits.prim[sel]
        u = hits.bary[sel, 0:1]
        v = hits.bary[sel, 1:2]
        w = (1.0 - u - v, u, v)
        if m.texture is not None and m.corner_uvs is not None:
            c = m.corner_uvs[prim].astype(np.float64)
            uv = w[0] * c[:, 0] + w[1] * c[:, 1] + w[2] * c[:, 2]
            out[sel] = sample_texture(m.texture, uv)
        else:
            c = m.corner_colors[prim].astype(np.float64)
            out[sel] = w[0] * c[:, 0] + w[1] * c[:, 1] + w[2] * c[:, 2]
    return out


def sample_texture(texture: Texture, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of (n, 2) uv (v up, origin bottom-left) → (n, 3) float64, scale and bias applied."""
    img = texture.image
    h, w = img.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    out = np.zeros((uv.shape[0], 3))
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi, okx = _wrap(x0 + dx, w, texture.wrap_s)
            yi, oky = _wrap(y0 + dy, h, texture.wrap_t)
            texel = img[yi, xi].astype(np.float64) * (okx & oky)[:, None]
            out += wx * wy * texel
    return out * texture.scale + texture.bias


def _wrap(i: np.ndarray, n: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    i = i.astype(np.int64)
    ok = np.ones(i.shape, bool)
    if mode == "clamp":
        return np.clip(i, 0, n - 1), ok
    if mode == "black":
        ok = (i >= 0) & (i < n)
        return np.clip(i, 0, n - 1), ok
    if mode == "mirror":
        period = np.mod(i, 2 * n)
        return np.where(period < n, period, 2 * n - 1 - period), ok
    return np.mod(i, n), ok


def shade(
    scene: RayScene,
    position: np.ndarray,
    normal: np.ndarray,
    view_dir: np.ndarray,
    albedo: np.ndarray,
    light_uv: np.ndarray | None,
    dome_xi: np.ndarray | None,
    lights: tuple[Light, ...],
) -> Shading:
    """Shade n surface points with ray-traced visibility.

    position, normal (outward), view_dir (camera → point): (n, 3) float64 world space.
    light_uv: (n, 2) light samples in [-1, 1]^2 for area lights, None for the root sample
    (sampling weight 1): visibility of the centre (or, below its horizon, of the lit part's
    centroid) and the irradiance of the whole light (module docstring).
    dome_xi: (n, k, 2) uniform [0, 1) numbers for k cosine-weighted dome rays per point, None
    for no dome visibility rays (visibility 1).
    """
    n = position.shape[0]
    facing = normal * np.where(np.einsum("ij,ij->i", normal, view_dir) > 0.0, -1.0, 1.0)[:, None]
    origin = position + facing * scene.offset_at(position)[:, None]
    centre = 0.5 * np.add(*scene.snapshot.bounds())
    irr = np.zeros((n, len(lights), 3))
    vis = np.ones((n, len(lights)))
    weight = np.ones((n, len(lights)))
    uv = np.zeros((n, 2)) if light_uv is None else light_uv
    for li, light in enumerate(lights):
        if light.kind == "dome":
            irr[:, li] = lightlib.dome_irradiance(light)
            if dome_xi is not None:
                vis[:, li] = _dome_visibility(scene, origin, facing, dome_xi)
            continue
        sample = lightlib.sample_light(light, uv[:, 0], uv[:, 1], centre)
        e, to_light, dist = lightlib.irradiance(sample, position, facing)
        irr[:, li] = e
        if light_uv is not None:
            weight[:, li] = sample.weight
        elif light.is_area:
            # root sample of an area light: the whole light's irradiance (module docstring);
            # the shadow ray goes to the centre where the centre lights the point, else to the
            # centroid of the part of the light that does (the centre is below its horizon)
            irr[:, li], towards = lightlib.area_irradiance(light, position, facing, centre)
            _, to_mean, dist_mean = lightlib.irradiance(towards, position, facing)
            below = ~np.any(e > 0.0, axis=-1)
            to_light = np.where(below[:, None], to_mean, to_light)
            dist = np.where(below, dist_mean, dist)
            e = irr[:, li]
        lit = np.nonzero(np.any(e > 0.0, axis=-1))[0]
        vis[:, li] = 0.0
        if lit.size:
            d = dist[lit]
            finite = np.isfinite(d)
            tmax = np.where(finite, d * (1.0 - 1e-6) - scene.ray_offset(np.where(finite, d, 0.0)), np.inf)
            blocked = scene.occluded(origin[lit], np.ascontiguousarray(to_light[lit]), tmax)
            vis[lit, li] = (~blocked).astype(np.float64)
    return Shading(albedo, irr, vis, weight)


def _dome_visibility(scene: RayScene, origin, facing, xi) -> np.ndarray:
    """(n,) fraction of k cosine-weighted rays per point that escape the scene."""
    n, k = xi.shape[:2]
    free = np.zeros(n)
    for j in range(k):
        d = lightlib.cosine_directions(facing, xi[:, j])
        free += ~scene.occluded(origin, d, np.full(n, np.inf))
    return free / k
