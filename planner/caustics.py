"""Photon tracing of caustics through dielectrics (paper §4.2.3: "we assume we use photon mapping").

Photons leave one point sample of a light (:func:`planner.lights.sample_light` at
``(light_u, light_v)``, the same parametrisation as soft shadows), aimed at the bounding sphere of
the scene's dielectrics (:attr:`usd_plugin.snapshot.MeshItem.dielectric`), and are traced with
embree through the glass: at every dielectric interface the photon refracts by Snell's law and
keeps the Fresnel transmittance ``1 - F`` (unpolarised, :func:`fresnel_dielectric`); under total
internal reflection it reflects with weight 1. The Fresnel-reflected part is not followed (its
caustic, ~4 % of the light at normal incidence, is left out here and in the reference alike),
so every photon has one deterministic path: the same photon re-sent at another light sample or
wavelength (the caustic flow, :mod:`planner.flow.caustic`) follows the same branch. The index
of refraction at the photon's wavelength is Cauchy's through the material's ``n_d`` and Abbe
number (:func:`planner.spectral.cauchy_ior`). A photon that has passed through glass deposits
on the first diffuse surface it hits (an LS+D path); photons that miss the glass are direct
light, which the shading's shadow rays already count (glass is opaque to them).

Photon flux, per unit light radiance (scene units^2 x sr), for N photons: a positional light's
sample is a point of intensity ``area x cos_l`` (``cos_l`` against the light's normal, 1 for a
sphere) and a photon's direction is uniform in a cone of solid angle ``Omega`` that holds the
glass seen from any point of the light (the same directions at every light sample): ``Phi = area cos_l Omega / N``; a distant light's photons start on the disk (radius R)
perpendicular to its direction that covers the glass: ``Phi = pi R^2 / N``. The irradiance
estimate of a pixel is the flux landing in its footprint over the footprint's area
(:func:`footprint_density`), so ``irradiance = radiance x sum Phi / A``, as
:func:`planner.lights.irradiance` is for direct light.

Random numbers: a scrambled Sobol' set (:class:`scipy.stats.qmc.Sobol`), seeded, one row per
photon, fixed across samples. World space, scene units, float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from planner import lights as lightlib
from planner.spectral import cauchy_ior, wavelength_nm
from usd_plugin.snapshot import Light, SceneSnapshot

#: photons per light of the root caustic by default (``--photons``)
DEFAULT_PHOTONS = 1 << 20
#: most interfaces a photon crosses (refractions and total internal reflections) before it is dropped
MAX_INTERFACES = 12
#: light kinds that cast caustics (a dome's light comes from everywhere)
CAUSTIC_LIGHT_KINDS = ("rect", "disk", "sphere", "distant")


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """(n,) unpolarised Fresnel reflectance at a dielectric interface.

    cos_i (n,) cosine of the incidence angle (>= 0); eta (n,) = n_incident / n_transmitted.
    1 under total internal reflection.
    """
    cos_i = np.clip(np.asarray(cos_i, np.float64), 0.0, 1.0)
    eta = np.asarray(eta, np.float64)
    sin2_t = eta * eta * (1.0 - cos_i * cos_i)
    tir = sin2_t >= 1.0
    cos_t = np.sqrt(np.clip(1.0 - sin2_t, 0.0, None))
    rs = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    rp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    return np.where(tir, 1.0, 0.5 * (rs * rs + rp * rp))


def refract(d: np.ndarray, n: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Snell's law: (refracted unit directions (n, 3), total internal reflection (n,) bool).

    d (n, 3) unit incident directions; n (n, 3) unit normals on the incident side (d . n <= 0);
    eta (n,) = n_incident / n_transmitted. Where light is totally reflected the mirror direction
    is returned instead.
    """
    cos_i = -np.einsum("ij,ij->i", d, n)
    sin2_t = eta * eta * (1.0 - cos_i * cos_i)
    tir = sin2_t > 1.0
    cos_t = np.sqrt(np.clip(1.0 - sin2_t, 0.0, None))
    t = eta[:, None] * d + (eta * cos_i - cos_t)[:, None] * n
    mirror = d + 2.0 * cos_i[:, None] * n
    out = np.where(tir[:, None], mirror, t)
    return out / np.linalg.norm(out, axis=-1, keepdims=True), tir


def dielectric_items(snapshot: SceneSnapshot) -> np.ndarray:
    """(n_items,) bool: which meshes of ``snapshot`` are dielectric."""
    return np.asarray([m.dielectric is not None for m in snapshot.meshes], bool)


def has_caustics(snapshot: SceneSnapshot) -> bool:
    """Whether ``snapshot`` has a dielectric and a light that can cast a caustic through it."""
    return bool(dielectric_items(snapshot).any()) and any(l.kind in CAUSTIC_LIGHT_KINDS for l in snapshot.lights)


def glass_points(snapshot: SceneSnapshot) -> np.ndarray:
    """(n, 3) the points of every dielectric mesh."""
    return np.concatenate([m.points for m in snapshot.meshes if m.dielectric is not None])


def glass_sphere(snapshot: SceneSnapshot) -> tuple[np.ndarray, float]:
    """(centre (3,), radius) of a sphere holding every dielectric mesh's points."""
    pts = glass_points(snapshot)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    return centre, float(np.linalg.norm(pts - centre, axis=-1).max()) * (1.0 + 1e-6)


def photon_numbers(n: int, seed: int) -> np.ndarray:
    """(n, 2) scrambled Sobol' numbers in [0, 1) that define n photons (fixed across samples)."""
    m = int(np.ceil(np.log2(max(n, 2))))
    return qmc.Sobol(2, scramble=True, seed=seed).random_base2(m)[:n]


@dataclass
class Landing:
    """Where n photons end: ``landed`` (n,) bool (deposited on a diffuse surface after glass);
    ``position`` (n, 3) world, ``normal`` (n, 3) unit geometric; ``item``, ``prim`` (n,) int32,
    ``bary`` (n, 2) of the receiver triangle; ``flux`` (n,) per unit radiance (module doc);
    ``path`` (n,) int64 a hash of the sequence of (item, triangle, reflected) of the interfaces
    crossed: two photons with the same path went through the same faces the same way."""

    landed: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    item: np.ndarray
    prim: np.ndarray
    bary: np.ndarray
    flux: np.ndarray
    path: np.ndarray | None = None


#: multiplier of the path hash (:attr:`Landing.path`), a 61-bit prime's neighbour
_PATH_PRIME = np.int64(1_000_003)


def emit(light: Light, light_u: float, light_v: float, xi: np.ndarray, snapshot: SceneSnapshot):
    """Photon origins (n, 3), unit directions (n, 3) and flux per unit radiance (n,) of one light
    sample, aimed at the glass (module docstring): photon i aims at the same point of a
    rectangle through the glass at every light sample."""
    centre, radius = glass_sphere(snapshot)
    sample = lightlib.sample_light(light, light_u, light_v, lightlib.scene_centre(snapshot))
    n = xi.shape[0]
    if sample.direction is not None:  # distant: parallel photons over a disk covering the glass
        w = -sample.direction[0]
        a, b = lightlib._basis(w)
        r = radius * np.sqrt(xi[:, 0])
        phi = 2.0 * np.pi * xi[:, 1]
        far = 4.0 * radius + 1.0
        origin = centre - far * w + (r * np.cos(phi))[:, None] * a + (r * np.sin(phi))[:, None] * b
        return origin, np.broadcast_to(w, (n, 3)).copy(), np.full(n, np.pi * radius**2 / n)
    p = sample.position[0]
    # the photon is a point of a rectangle through the glass's centre, facing the light's centre,
    # that holds the glass seen from any point of the light (the hull of its projections from the
    # light's corners: a projective map keeps convex sets): the same photon (xi) aims at the same
    # point when the light sample moves, so the caustic's outline (set by the glass's edges, as a
    # shadow's by its occluder's) moves as it does
    scene_c = lightlib.scene_centre(snapshot)
    c0 = lightlib.sample_light(light, 0.0, 0.0, scene_c).position[0]
    corners = lightlib.sample_light(light, np.array([-1.0, 1.0, -1.0, 1.0, 0.0]),
                                    np.array([-1.0, -1.0, 1.0, 1.0, 0.0]), scene_c).position
    axis = centre - c0
    axis = axis / np.linalg.norm(axis)
    a, b = lightlib._basis(axis)
    pts = glass_points(snapshot)
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for q in corners:
        depth = (pts - q) @ axis
        if np.any(depth <= 1e-9 * radius):
            raise ValueError(f"caustics: light {light.prim_path} is not in front of all the glass")
        x = q + (pts - q) * (((centre - q) @ axis) / depth)[:, None] - centre
        uv = np.stack([x @ a, x @ b], axis=-1)
        lo, hi = np.minimum(lo, uv.min(axis=0)), np.maximum(hi, uv.max(axis=0))
    pad = 1e-3 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    ta = lo[0] + (hi[0] - lo[0]) * xi[:, 0]
    tb = lo[1] + (hi[1] - lo[1]) * xi[:, 1]
    target = centre + ta[:, None] * a + tb[:, None] * b
    d = target - p
    dist = np.linalg.norm(d, axis=-1)
    d = d / dist[:, None]
    cos_t = np.abs(d @ axis)
    cos_l = np.ones(n) if sample.normal is None else np.clip(d @ sample.normal, 0.0, None)
    w_l = np.broadcast_to(np.asarray(sample.weight, np.float64), (1,))[0]
    area_t = float(np.prod(hi - lo))
    solid_angle = area_t / n * cos_t / (dist * dist)  # of each photon's share of the rectangle
    return np.broadcast_to(p, (n, 3)).copy(), d, sample.area * cos_l * solid_angle * w_l


def trace_photons(rs, light: Light, light_u: float, light_v: float, wavelength: float, xi: np.ndarray) -> Landing:
    """Trace the photons ``xi`` (n, 2) of one light sample at one wavelength sample (in [-1, 1])
    through the dielectrics of ``rs.snapshot`` (a :class:`planner.raytrace.RayScene`)."""
    snap = rs.snapshot
    n = xi.shape[0]
    o, d, flux = emit(light, light_u, light_v, xi, snap)
    nm = float(wavelength_nm(wavelength))
    ior = np.asarray([cauchy_ior(nm, m.dielectric.ior, m.dielectric.abbe) if m.dielectric else 0.0
                      for m in snap.meshes], np.float64)
    out = Landing(np.zeros(n, bool), np.full((n, 3), np.nan), np.zeros((n, 3)), np.full(n, -1, np.int32),
                  np.full(n, -1, np.int32), np.zeros((n, 2)), flux.copy(), np.zeros(n, np.int64))
    alive = np.arange(n)
    through = np.zeros(n, bool)
    tmin = np.zeros(n)
    for _ in range(MAX_INTERFACES + 1):
        if alive.size == 0:
            break
        hits = rs.intersect(o[alive], d[alive], None, tmin[alive])
        hit = hits.hit
        idx, sub = alive[hit], np.nonzero(hit)[0]
        hs = type(hits)(hits.t[sub], hits.item[sub], hits.prim[sub], hits.bary[sub])
        pos, n_out = rs.surface(hs, o[idx], d[idx])
        glass = ior[hs.item] > 0.0
        land = ~glass & through[idx]
        li = idx[land]
        out.landed[li] = True
        out.position[li], out.normal[li] = pos[land], n_out[land]
        out.item[li], out.prim[li], out.bary[li] = hs.item[land], hs.prim[land], hs.bary[land]
        g = np.nonzero(glass)[0]
        gi = idx[g]
        dg = d[gi]
        entering = np.einsum("ij,ij->i", dg, n_out[g]) < 0.0
        nf = np.where(entering[:, None], n_out[g], -n_out[g])
        n_glass = ior[hs.item[g]]
        eta = np.where(entering, 1.0 / n_glass, n_glass)
        new_d, tir = refract(dg, nf, eta)
        f = fresnel_dielectric(-np.einsum("ij,ij->i", dg, nf), eta)
        out.flux[gi] *= np.where(tir, 1.0, 1.0 - f)
        key = (hs.item[g].astype(np.int64) * (1 << 24) + hs.prim[g]) * 2 + tir
        with np.errstate(over="ignore"):
            out.path[gi] = out.path[gi] * _PATH_PRIME + key + 1
        d[gi] = new_d
        o[gi] = pos[g]
        tmin[gi] = rs.offset_at(pos[g])
        through[gi] = True
        alive = gi
    return out


def footprint_density(landing: Landing, camera, lens=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Screen position (n, 3: x, y pixels, camera depth) of every landed photon and its
    irradiance weight (n,): flux x pixels per unit receiver area ``|det J|`` of the receiver's
    tangent plane to the screen (a pixel's footprint is ``1 / |det J|`` scene units^2), so the sum
    of the weights of the photons in a pixel is that pixel's mean irradiance per unit radiance.
    ``camera``: a :class:`planner.camera.ThinLensCamera`; photons not landed get weight 0."""
    from planner.flow.camera import project

    ok = landing.landed
    x = np.where(ok[:, None], landing.position, 0.0)
    nrm = np.where(ok[:, None], landing.normal, np.array([0.0, 0.0, 1.0]))
    a, b = lightlib._basis_many(nrm)
    depth = np.abs(x - camera.state.world_from_camera[:3, 3]).max(axis=-1) + 1.0
    eps = 1e-4 * depth
    q = project(camera, x, *lens)
    qa = project(camera, x + eps[:, None] * a, *lens)
    qb = project(camera, x + eps[:, None] * b, *lens)
    det = ((qa[:, 0] - q[:, 0]) * (qb[:, 1] - q[:, 1]) - (qa[:, 1] - q[:, 1]) * (qb[:, 0] - q[:, 0])) / (eps * eps)
    weight = np.where(ok & np.isfinite(det) & (q[:, 2] > 0.0), landing.flux * np.abs(det), 0.0)
    return q, weight, ok & (weight > 0.0)
