"""Light sampling and unshadowed irradiance (paper §4.2.2: light samples of the area light).

A light sample ``(light_u, light_v)`` in [-1, 1]^2 (DESIGN.md sample domain) picks one point
(or, for a distant light, one direction) of every area light; ``(0, 0)`` is the light's centre,
the root sample the LDI is shaded with. Averaging the irradiance of point samples uniform over
the parameter square gives the area light's irradiance:

- rect: ``x = u w / 2, y = v h / 2`` on the local XY plane, emitting towards -Z;
- disk: the *elliptical grid map* of ``(u, v)`` (Fong 2015: ``x = u sqrt(1 - v^2/2)``,
  ``y = v sqrt(1 - u^2/2)``) times the radius, emitting towards -Z. Unlike the concentric map
  it is smooth, so the shadow flow stays smooth in (u, v) for the RBF model; it is not
  area-preserving, so each sample carries the weight ``|J(u, v)| / (pi / 4)`` (mean 1 over the
  square) that makes a uniform average over (u, v) a uniform average over the disk;
- sphere: a disk (same map and weight) of the sphere's radius facing the snapshot's bounds centre (a fixed
  parametrisation shared by all pixels, so shadow flow has one light position per sample),
  emitting with the sphere's projected area ``pi r^2`` in every direction;
- distant: a direction inside the cone of half-angle ``angle / 2`` around -Z (same map and weight);
- dome: constant radiance from the upper hemisphere of every surface point: its visibility is
  ambient occlusion, estimated with cosine-weighted rays (:func:`cosine_directions`).

All geometry is world space, scene units, float64. Irradiance is ``radiance x cos x area / d^2``
per point sample; colours are linear RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.camera import concentric_disk
from usd_plugin.snapshot import Light, SceneSnapshot


@dataclass(frozen=True)
class LightSample:
    """Where one light is at n light samples (one per shading point).

    For positional lights ``position`` is (n, 3) and ``direction`` None; for distant lights
    ``direction`` is (n, 3), unit vectors *towards* the light, and ``position`` None.
    ``normal`` is the emitting side's (3,) unit normal (rect / disk) or None (isotropic).
    ``area`` (scene units^2) turns radiance into intensity; for distant lights it is 1.
    """

    position: np.ndarray | None
    direction: np.ndarray | None
    normal: np.ndarray | None
    area: float
    radiance: np.ndarray  # (3,) float64
    weight: np.ndarray | float = 1.0  # (n,) sampling weight of a disk-mapped sample (mean 1)


def sample_light(light: Light, u, v, scene_centre: np.ndarray) -> LightSample:
    """The light's points (or directions) at light samples ``(u, v)`` in [-1, 1]^2, (n,) each."""
    u = np.atleast_1d(np.asarray(u, np.float64))
    v = np.atleast_1d(np.asarray(v, np.float64))
    m = light.world_from_light
    axes = m[:3, :3]
    origin = m[:3, 3]
    dx, dy = elliptical_disk(u, v)
    weight = elliptical_weight(u, v)
    zero = np.zeros_like(dx)
    if light.kind == "distant":
        tan_half = np.tan(np.radians(light.angle) * 0.5)
        local = np.stack([dx * tan_half, dy * tan_half, np.ones_like(dx)], axis=-1)  # +Z: to light
        d = local @ axes.T
        return LightSample(None, d / np.linalg.norm(d, axis=-1, keepdims=True), None, 1.0, light.radiance, weight)
    sx, sy = np.linalg.norm(axes[:, 0]), np.linalg.norm(axes[:, 1])
    if light.kind == "rect":
        local = np.stack([0.5 * u * light.width, 0.5 * v * light.height, zero], axis=-1)
        area = light.width * light.height * sx * sy
        return LightSample(origin + local @ axes.T, None, _unit(-axes[:, 2]), area, light.radiance)
    if light.kind == "disk":
        local = np.stack([dx * light.radius, dy * light.radius, zero], axis=-1)
        area = np.pi * light.radius**2 * sx * sy
        return LightSample(origin + local @ axes.T, None, _unit(-axes[:, 2]), area, light.radiance, weight)
    if light.kind == "sphere":
        radius = light.radius * float(np.cbrt(abs(np.linalg.det(axes))))
        area = np.pi * radius**2 if radius > 0.0 else 1.0  # radius 0: intensity = radiance
        if not light.is_area:
            return LightSample(np.broadcast_to(origin, (u.size, 3)), None, None, area, light.radiance)
        towards = scene_centre - origin
        w = _unit(towards) if np.linalg.norm(towards) > 0.0 else np.array([0.0, 0.0, 1.0])
        a, b = _basis(w)
        p = origin + radius * (dx[:, None] * a + dy[:, None] * b)
        return LightSample(p, None, None, area, light.radiance, weight)
    raise ValueError(f"sample_light: {light.kind} lights have no light sample")


def irradiance(sample: LightSample, position: np.ndarray, normal: np.ndarray):
    """Unshadowed irradiance at surfaces from one light sample per surface point.

    position, normal: (n, 3) float64 world space (normal facing the viewer); the sample's
    arrays are (n, 3) or broadcast to it. Returns (irradiance (n, 3) float64, unit direction to
    the light (n, 3), distance to the light (n,), inf for distant lights).
    """
    radiance = np.asarray(sample.radiance, np.float64)
    if sample.direction is not None:
        to_light = np.broadcast_to(sample.direction, position.shape)
        cos_s = np.clip(np.einsum("ij,ij->i", normal, to_light), 0.0, None)
        return cos_s[:, None] * radiance[None, :], to_light, np.full(position.shape[0], np.inf)
    delta = sample.position - position
    dist2 = np.maximum(np.einsum("ij,ij->i", delta, delta), 1e-300)
    dist = np.sqrt(dist2)
    to_light = delta / dist[:, None]
    cos_s = np.clip(np.einsum("ij,ij->i", normal, to_light), 0.0, None)
    cos_l = 1.0 if sample.normal is None else np.clip(-(to_light @ sample.normal), 0.0, None)
    e = sample.area * cos_s * cos_l / dist2
    return e[:, None] * radiance[None, :], to_light, dist


#: Gauss-Legendre nodes per axis of the parameter square where the whole light is above a
#: surface's horizon (a smooth integrand): on Bouncing Cubes' floor 4 x 4 is within 2e-5 of an
#: 8 x 8 rule (the centre sample alone is 3 % off)
AREA_GAUSS_NODES = 4
#: midpoint samples per axis where the horizon cuts the light (the integrand has a kink):
#: 16 x 16 is within 0.5 % of a 64 x 64 rule on Bouncing Cubes' pink front face, which sees a
#: fifth of the softbox
AREA_HORIZON_SAMPLES = 8


def area_irradiance(light: Light, position: np.ndarray, normal: np.ndarray,
                    scene_centre: np.ndarray) -> tuple[np.ndarray, LightSample]:
    """Unshadowed irradiance of a whole area light, and where its light comes from.

    The mean over the parameter square [-1, 1]^2 of the sample irradiance times the sample's
    weight: the expectation of what the distribution samples ``(light_u, light_v)`` receive
    without occluders (for a rect light the form-factor irradiance). Unlike the centre sample's
    irradiance it is not zero where the light's centre lies below a surface's horizon while part
    of the light does not (a face turned just away from the centre, the soft terminator of a
    curved surface). Quadrature: :data:`AREA_GAUSS_NODES` Gauss-Legendre nodes per axis where
    the light's bounding sphere (cone, for a distant light) lies wholly above the tangent plane,
    :data:`AREA_HORIZON_SAMPLES` midpoints per axis where it may not (the clipped cosine has a
    kink there), 0 where it lies wholly below.

    position, normal: (m, 3) float64 world space (normal facing the viewer). Returns
    (irradiance (m, 3) float64 linear RGB, centroid): ``centroid`` is a :class:`LightSample`
    with one point (or, for a distant light, one unit direction towards the light) per surface
    point, the irradiance-weighted mean of the light samples that reach it: it lies on the lit
    part of the light (a convex set: the light's plane, or cone, cut by the surface's tangent
    plane), so a shadow ray towards it tests the light that actually shines there. Where no
    sample reaches the point the centroid is the light's centre and the irradiance 0.
    """
    m = position.shape[0]
    centre = sample_light(light, 0.0, 0.0, scene_centre)
    distant = centre.direction is not None
    point0 = (centre.direction if distant else centre.position)[0]
    if distant:  # elevation of the cone's axis against the cone's half-angle
        reach = np.sin(min(np.radians(light.angle) * 0.5, 0.5 * np.pi))
        height = normal @ point0
    else:  # height of the light's centre over the tangent plane against the light's radius
        corners = sample_light(light, np.array([-1.0, 1.0, -1.0, 1.0, 0.0, 0.0]),
                               np.array([-1.0, -1.0, 1.0, 1.0, -1.0, 1.0]), scene_centre).position
        reach = float(np.max(np.linalg.norm(corners - point0, axis=-1))) * (1.0 + 1e-9)
        height = np.einsum("ij,ij->i", point0 - position, normal)
    smooth = height > reach
    cut = ~smooth & (height >= -reach)
    scalar = np.zeros(m)
    mean = np.broadcast_to(point0, (m, 3)).copy()
    g, gw = np.polynomial.legendre.leggauss(AREA_GAUSS_NODES)
    k = AREA_HORIZON_SAMPLES
    mid = (np.arange(k) + 0.5) / k * 2.0 - 1.0
    for sel, nodes, weights in ((smooth, g, gw / 2.0), (cut, mid, np.full(k, 1.0 / k))):
        u, v = (a.reshape(-1) for a in np.meshgrid(nodes, nodes, indexing="ij"))
        wuv = np.outer(weights, weights).reshape(-1)
        samples = sample_light(light, u, v, scene_centre)
        wuv = wuv * np.broadcast_to(np.asarray(samples.weight, np.float64), wuv.shape)
        idx = np.nonzero(sel)[0]
        for chunk in np.array_split(idx, max(1, -(-idx.size * u.size // _QUADRATURE_BLOCK))):
            if chunk.size:
                scalar[chunk], mean[chunk] = _quadrature(samples, wuv, position[chunk], normal[chunk], point0)
    total = scalar[:, None] * np.asarray(centre.radiance, np.float64)[None, :]
    if distant:
        mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
        return total, LightSample(None, mean, None, centre.area, centre.radiance)
    return total, LightSample(mean, None, centre.normal, centre.area, centre.radiance)


#: (points x light samples) per block of :func:`_quadrature`: its 512 kB float64 temporaries
#: stay in cache (blocks of 1 << 20 ran 3x slower)
_QUADRATURE_BLOCK = 1 << 16


def _quadrature(samples: LightSample, wuv: np.ndarray, position: np.ndarray, normal: np.ndarray, point0):
    """Weighted sum over S light samples of the irradiance per unit radiance at m points.

    samples: S points (or directions) of one light; wuv (S,) quadrature weight times sampling
    weight; position, normal (m, 3). The same ``radiance x cos x area / d^2`` as
    :func:`irradiance`, written as (m, S) products: ``n . (l - p)`` and ``|l - p|^2`` are matrix
    products, and for a planar light ``-(l - p) . n_l`` is one number per point. Returns
    (irradiance per unit radiance (m,), irradiance-weighted mean sample point or direction
    (m, 3), ``point0`` where no sample reaches a point).
    """
    if samples.direction is not None:
        d = samples.direction  # (S, 3) unit, towards the light
        e = np.clip(normal @ d.T, 0.0, None) * wuv
        point = d
    else:  # relative to the light's centre: no cancellation far from the origin
        point = samples.position - point0  # (S, 3)
        q = position - point0  # (m, 3)
        ns = normal @ point.T - np.einsum("ij,ij->i", normal, q)[:, None]  # n . (l - p)
        dist2 = np.maximum(np.einsum("ij,ij->i", point, point)[None, :] - 2.0 * (q @ point.T)
                           + np.einsum("ij,ij->i", q, q)[:, None], 1e-300)
        e = np.clip(ns, 0.0, None) / dist2
        if samples.normal is None:  # isotropic (sphere): cos_s area / d^2
            e /= np.sqrt(dist2)
        else:  # cos_s cos_l area / d^2 with cos_l d = -(l - p) . n_l
            nl = (q @ samples.normal)[:, None] - (point @ samples.normal)[None, :]
            e *= np.clip(nl, 0.0, None) / dist2
        e *= samples.area * wuv
    mass = e.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(mass[:, None] > 0.0, (e @ point) / mass[:, None], 0.0)
    if samples.direction is None:
        mean = mean + point0
    else:
        mean = np.where(mass[:, None] > 0.0, mean, point0)
    return mass, mean


def elliptical_disk(u, v) -> tuple[np.ndarray, np.ndarray]:
    """Smooth map of the square [-1, 1]^2 onto the unit disk (Fong 2015, elliptical grid mapping)."""
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    return u * np.sqrt(1.0 - 0.5 * v * v), v * np.sqrt(1.0 - 0.5 * u * u)


def elliptical_weight(u, v) -> np.ndarray:
    """|Jacobian| of :func:`elliptical_disk` divided by its mean pi / 4: a uniform average over the
    square of ``f(map(u, v)) * weight`` is the uniform average of f over the disk."""
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    a = np.sqrt(np.maximum(1.0 - 0.5 * v * v, 1e-300))
    b = np.sqrt(np.maximum(1.0 - 0.5 * u * u, 1e-300))
    det = a * b - (u * v) ** 2 / (4.0 * a * b)
    return np.abs(det) / (np.pi / 4.0)


def dome_irradiance(light: Light) -> np.ndarray:
    """(3,) unshadowed irradiance of a constant dome on any surface: ``pi L``."""
    return np.pi * np.asarray(light.radiance, np.float64)


def cosine_directions(normal: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Cosine-weighted hemisphere directions about ``normal`` (n, 3) from ``xi`` (n, 2) in [0, 1)."""
    dx, dy = concentric_disk(2.0 * xi[:, 0] - 1.0, 2.0 * xi[:, 1] - 1.0)
    dz = np.sqrt(np.clip(1.0 - dx * dx - dy * dy, 0.0, None))
    a, b = _basis_many(normal)
    d = dx[:, None] * a + dy[:, None] * b + dz[:, None] * normal
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def scene_centre(snapshot: SceneSnapshot) -> np.ndarray:
    lo, hi = snapshot.bounds()
    return 0.5 * (lo + hi)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _basis(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = _basis_many(w[None, :])
    return a[0], b[0]


def _basis_many(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangents of unit normals (n, 3) (Duff et al. 2017)."""
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=-1)
    s = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=-1)
    return t, s
