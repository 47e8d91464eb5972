"""Hand-made snapshots (no USD) for unit tests of the planner and the reference."""

from __future__ import annotations

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from usd_plugin.snapshot import CameraState, Light, MeshItem, SceneSnapshot


def mesh_item(vertices, faces, object_id: int, color=(0.5, 0.5, 0.5), path=None) -> MeshItem:
    """A MeshItem from (N, 3) vertices and (M, 3) faces with one constant colour."""
    faces = np.asarray(faces, np.int32)
    m = faces.shape[0]
    return MeshItem(
        prim_path=path or f"/World/obj{object_id}",
        object_id=object_id,
        points=np.asarray(vertices, np.float64),
        triangles=faces,
        face_index=np.arange(m, dtype=np.int32),
        corner_colors=np.broadcast_to(np.asarray(color, np.float32), (m, 3, 3)).copy(),
    )


def look_down_z(distance: float, focal=5.0, aperture=3.6, f_stop=0.0, focus=0.0) -> CameraState:
    """A camera at (0, 0, distance) looking down -Z (scene units)."""
    m = np.eye(4)
    m[2, 3] = distance
    return CameraState("/World/Camera", m, focal, aperture, aperture, f_stop=f_stop, focus_distance=focus)


def point_light(position, radiance=100.0) -> Light:
    m = np.eye(4)
    m[:3, 3] = position
    return Light("/World/Light", "sphere", np.full(3, radiance), m, radius=0.0, treat_as_point=True)


def snapshot(items, camera, lights=(), time=1.0) -> SceneSnapshot:
    return SceneSnapshot(time, camera, tuple(items), tuple(lights))


class StaticScene:
    """A Scene stand-in over one fixed snapshot (what planner and reference ask of a scene)."""

    def __init__(self, snap: SceneSnapshot):
        self.snap = snap

    def camera_at(self, time, camera=None):
        return self.snap.camera

    def snapshot(self, time, camera=None, base_time=None):
        return self.snap

    def has_motion(self, t0, t1, camera=None):
        return False


FLOW_DIMS = {1: ("time",), 2: ("lens_u", "lens_v"), 3: ("time", "lens_u", "lens_v")}


def make_flow_model(offsets, n_d: int, kinks=(), valid=None) -> FlowModel:
    """A FlowModel over 13 pilots from ``offsets(pilots) -> (F, H, W, K, 3)``; root = pixel centres."""
    from planner.pilots import pilot_samples
    from planner.rbf import factor_pilots

    pilots = pilot_samples(n_d, 12)
    basis = factor_pilots(pilots, 1, hinges=tuple((0, v) for v in kinks))
    off = np.asarray(offsets(pilots), np.float64)
    f_, h, w = off.shape[:3]
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    root = np.zeros((f_, h, w, 3), np.float32)
    root[..., 0], root[..., 1], root[..., 2] = xs, ys, 10.0
    valid = np.ones((f_, h, w), bool) if valid is None else valid
    return FlowModel(SampleDomain(FLOW_DIMS[n_d]), pilots, root, off.astype(np.float32), valid, basis.kernel_scale, 1,
                     basis.condition_number, time_kinks=tuple(kinks))
