"""Camera and view flow (paper §4.2.4): project world points through A(u, v, t) and a view offset.

The camera at time t (its motion) with a thin-lens sample ``(lens_u, lens_v)`` projects a world
point to (screen x, screen y, depth). A stereo / light-field view ``(view_u, view_v)`` moves the
centre of projection in the camera's XY plane by ``view * baseline / 2`` while keeping the
zero-parallax plane at the focus distance: an off-axis projection, which is exactly the thin
lens's projection through that point of the lens plane, so one formula serves both.
"""

from __future__ import annotations

import numpy as np

from planner.camera import ThinLensCamera


def project(
    camera: ThinLensCamera,
    points_world: np.ndarray,
    lens_u: float = 0.0,
    lens_v: float = 0.0,
    view_offset: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """(n, 3) float64 (screen x, screen y in pixels, depth in scene units) of world points.

    ``lens_u, lens_v`` are a point of the unit disk (see :mod:`planner.camera`); ``view_offset``
    is the centre of projection in camera XY, scene units (0 for the root view).
    """
    m = camera.state.camera_from_world
    return camera.project(points_world @ m[:3, :3].T + m[:3, 3], lens_u, lens_v, view_offset)
