"""Thin-lens camera model: primary rays and projection (paper §4.2.4, the matrix A(u, v, t)).

One model serves the LDI render, the ground-truth ray tracer and (later) the camera flow, so
the three agree by construction.

Conventions (DESIGN.md "Conventions"):
- camera space is USD's (looks down -Z, +Y up); *depth* is ``-z_camera`` in scene units;
- screen space is pixels, x right, y down; the centre of pixel (i, j) is (i + 0.5, j + 0.5);
- the horizontal aperture sets the horizontal field of view, the vertical one follows the
  image aspect ratio;
- the lens sample ``(lens_u, lens_v)`` is a point of the unit disk itself (the lens domain is
  the disk inside [-1, 1]^2), scaled to the aperture of radius ``CameraState.lens_radius``: the
  flow is then linear in the lens sample (smooth for the RBF model, paper §4.3), where a
  square-to-disk map would put kinks into it. Samplers that need a square (the reference's
  stratification) go through :func:`concentric_disk` first. The focal plane is planar at
  ``z = -focus_distance`` (at infinity for a camera without one: views are then parallel).
All maths here is float64.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from usd_plugin.snapshot import CameraState


def concentric_disk(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map [-1, 1]^2 onto the unit disk, area-preserving (Shirley & Chiu 1997).

    ``(0, 0)`` maps to the centre. Inputs and outputs are float64 arrays of one shape.
    """
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    r = np.where(np.abs(u) > np.abs(v), u, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(
            np.abs(u) > np.abs(v),
            (np.pi / 4.0) * (v / u),
            np.pi / 2.0 - (np.pi / 4.0) * (u / v),
        )
    theta = np.where((u == 0.0) & (v == 0.0), 0.0, theta)
    return r * np.cos(theta), r * np.sin(theta)


@dataclass(frozen=True)
class ThinLensCamera:
    """A :class:`CameraState` bound to an image size.

    ``film_x``/``film_y`` are film-plane coordinates at distance ``focal_length`` in front of
    the pinhole, in scene units.
    """

    state: CameraState
    width: int
    height: int

    @property
    def vertical_aperture(self) -> float:
        return self.state.vertical_aperture_for(self.width, self.height)

    @property
    def lens_radius(self) -> float:
        return self.state.lens_radius

    @property
    def focus_distance(self) -> float:
        """Distance of the focal plane (the views' zero-parallax plane) in scene units; ``inf``
        where the camera has none (USD's ``focusDistance`` 0, unset): stereo and light-field
        views are then parallel cameras converging at infinity. (The lens needs a focus
        distance: :mod:`planner.effects` gives a camera without one no lens dimensions. Before,
        the fallback was 1 scene unit: views converged 1 unit before the camera, and on a scene
        25 units away every stereo pixel left the frame, a black image.)"""
        d = self.state.focus_distance
        return d if d > 0.0 else np.inf

    def film_from_screen(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Screen pixels → film-plane coordinates (scene units)."""
        s = self.state
        x_ndc = 2.0 * np.asarray(x, np.float64) / self.width - 1.0
        y_ndc = 1.0 - 2.0 * np.asarray(y, np.float64) / self.height
        return (
            x_ndc * 0.5 * s.horizontal_aperture + s.horizontal_aperture_offset,
            y_ndc * 0.5 * self.vertical_aperture + s.vertical_aperture_offset,
        )

    def screen_from_film(self, fx: np.ndarray, fy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Film-plane coordinates (scene units) → screen pixels."""
        s = self.state
        x_ndc = (fx - s.horizontal_aperture_offset) / (0.5 * s.horizontal_aperture)
        y_ndc = (fy - s.vertical_aperture_offset) / (0.5 * self.vertical_aperture)
        return (x_ndc + 1.0) * 0.5 * self.width, (1.0 - y_ndc) * 0.5 * self.height

    def lens_point(self, lens_u, lens_v, view_offset=(0.0, 0.0)) -> np.ndarray:
        """Lens samples (points of the unit disk) → centres of projection, camera space, (..., 3) float64.

        ``view_offset`` (scene units, camera X and Y) moves the centre of projection for a
        stereo / light-field view; the zero-parallax plane stays at the focus distance (an
        off-axis projection), so a view is the same maths as a lens point.
        """
        dx = np.asarray(lens_u, np.float64)
        dy = np.asarray(lens_v, np.float64)
        dx, dy = np.broadcast_arrays(dx, dy)
        r = self.lens_radius
        return np.stack([dx * r + view_offset[0], dy * r + view_offset[1], np.zeros_like(dx)], axis=-1)

    def camera_rays(self, x, y, lens_u=0.0, lens_v=0.0, view_offset=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Rays through screen positions (pixels), lens samples and a view offset, in camera space.

        Returns origins and unit directions, (n, 3) float64 each.
        """
        fx, fy = self.film_from_screen(x, y)
        f = self.state.focal_length
        pinhole = np.stack([fx, fy, np.full_like(fx, -f)], axis=-1)
        if self.lens_radius <= 0.0 and not any(view_offset):
            origin = np.zeros_like(pinhole)
            direction = pinhole
        else:
            origin = np.broadcast_to(self.lens_point(lens_u, lens_v, view_offset), pinhole.shape)
            if np.isinf(self.focus_distance):  # converging at infinity: every ray parallel to the pinhole's
                direction = pinhole
            else:
                direction = pinhole * (self.focus_distance / f) - origin
        direction = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
        return np.ascontiguousarray(origin), direction

    def world_rays(self, x, y, lens_u=0.0, lens_v=0.0, view_offset=(0.0, 0.0)):
        """:meth:`camera_rays` moved to world space by the state's ``world_from_camera``."""
        m = self.state.world_from_camera
        o, d = self.camera_rays(x, y, lens_u, lens_v, view_offset)
        return o @ m[:3, :3].T + m[:3, 3], _normalize(d @ m[:3, :3].T)

    def project(self, points_camera: np.ndarray, lens_u=0.0, lens_v=0.0, view_offset=(0.0, 0.0)) -> np.ndarray:
        """Camera-space points → (screen x, screen y, depth), (..., 3) float64.

        The screen position is where the ray from the lens point through the 3D point crosses
        the focal plane, seen through the pinhole: the exact inverse of :meth:`camera_rays`.
        Depth is ``-z`` (scene units); points at or behind ``z = 0`` give non-finite x, y.
        """
        p = np.asarray(points_camera, np.float64)
        depth = -p[..., 2]
        f = self.state.focal_length
        if self.lens_radius <= 0.0 and not any(view_offset):
            with np.errstate(divide="ignore", invalid="ignore"):
                fx = f * p[..., 0] / depth
                fy = f * p[..., 1] / depth
        else:
            lens = self.lens_point(lens_u, lens_v, view_offset)
            d_f = self.focus_distance
            if np.isinf(d_f):  # the limit D -> inf of the expression below: a pinhole moved to the lens point
                with np.errstate(divide="ignore", invalid="ignore"):
                    fx = f * (p[..., 0] - lens[..., 0]) / depth
                    fy = f * (p[..., 1] - lens[..., 1]) / depth
            else:
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = d_f / depth
                q = lens + (p - lens) * t[..., None]
                fx = f * q[..., 0] / d_f
                fy = f * q[..., 1] / d_f
        sx, sy = self.screen_from_film(fx, fy)
        return np.stack([sx, sy, depth], axis=-1)

    def clip_distances(self, directions_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t_near, t_far), (n,) float64: where rays of unit world ``directions_world`` (n, 3)
        leaving the lens plane (``z = 0``, any lens point or view offset) cross the planes
        ``depth = near`` and ``depth = far`` of the camera's clippingRange (USD clips by depth
        along the view axis, as a GL projection does). A ray that does not go forwards gets an
        empty segment (``t_near = inf``)."""
        near, far = self.state.clipping_range
        forward = -(np.asarray(directions_world, np.float64) @ self.state.world_from_camera[:3, :3])[:, 2]
        with np.errstate(divide="ignore"):
            inv = np.where(forward > 0.0, 1.0 / np.maximum(forward, 1e-300), np.inf)
        return near * inv, np.where(forward > 0.0, far * inv, np.inf)

    def pixel_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Screen coordinates of all pixel centres, row-major, (H*W,) float64 each."""
        ys, xs = np.mgrid[0 : self.height, 0 : self.width]
        return xs.ravel() + 0.5, ys.ravel() + 0.5


def widen_camera(state: CameraState, width: int, height: int, guard: int | float) -> CameraState:
    """``state`` with its film widened by ``guard`` pixels on each side of a ``width x height`` frame.

    The widened camera images a ``(width + 2 guard) x (height + 2 guard)`` frame with the same
    focal length, the same pixel pitch (``horizontal_aperture / width`` scene units per pixel)
    and the same principal point (the aperture offsets, in scene units, are kept): the horizontal
    aperture scales by ``(width + 2 guard) / width`` and the authored vertical one by
    ``(height + 2 guard) / height`` (the vertical field of view follows the image aspect ratio,
    :meth:`CameraState.vertical_aperture_for`, which then gives the same pitch). Frame pixel
    ``(i, j)`` is pixel ``(i + guard, j + guard)`` of the widened image, ray for ray, so every
    screen-space flow in pixels is the frame's shifted by ``guard``. ``guard`` may be fractional
    (the guard-band probe's low-resolution film); 0 returns ``state`` itself.
    """
    if guard == 0:
        return state
    if guard < 0 or width < 1 or height < 1:
        raise ValueError(f"widen_camera: guard {guard} px on a {width}x{height} frame")
    return dataclasses.replace(
        state,
        horizontal_aperture=state.horizontal_aperture * (width + 2.0 * guard) / width,
        vertical_aperture=state.vertical_aperture * (height + 2.0 * guard) / height,
    )


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)
