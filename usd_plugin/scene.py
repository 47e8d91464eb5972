"""The USD scene adapter: a stage read as a Hydra renderer would, as :class:`SceneSnapshot` s.

:class:`Scene` opens a stage once (topology, materials, textures, object ids: read at the
stage's start time code) and evaluates it at any time code (points, transforms, visibility,
camera, lights). It forwards to one module per job:

=====================  ======================================================================
:mod:`.loading`         opening, composition errors and Tf diagnostics -> ``warnings``
:mod:`.items`           traversal, render items, PointInstancer expansion, object ids
:mod:`.sources`         per-gprim local geometry (mesh cage / implicit tessellation)
:mod:`.geometry`        polygon triangulation (fan / ear clipping)
:mod:`.implicit`        Cube, Sphere, Cylinder, Cone, Capsule, Plane tessellation
:mod:`.sampling`        float64 time sampling, UsdGeom velocity rules, matrices
:mod:`.materials`       UsdPreviewSurface / UsdUVTexture / displayColor -> albedo
:mod:`.textures`        texture files through OpenImageIO, colour-space decoding
:mod:`.camera`          UsdGeom.Camera -> CameraState, the auto-framing camera
:mod:`.lights`          UsdLux -> Light
=====================  ======================================================================

Paper §3.1: the input of minimal warping is a scene that can be re-evaluated at any sample of
the distribution domain; here "time" is the USD time code (frames).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from .camera import auto_camera, camera_state
from .errors import SceneError
from .items import discover
from .lights import read_light
from .loading import diagnostics, is_strict, open_stage
from .materials import MaterialReader
from .sampling import xform_sample_times
from .snapshot import CameraState, Light, MeshItem, SceneSnapshot
from .textures import TextureCache


class Scene:
    """A USD stage and its render items, evaluated at any time code (frames)."""

    def __init__(self, stage: Usd.Stage, path=None, warnings=(), strict: bool | None = None):
        """``strict`` (None: :func:`usd_plugin.loading.is_strict`): a missing or unreadable
        texture file is a SceneError instead of a warning."""
        self.stage = stage
        self.path = Path(path) if path is not None else Path(stage.GetRootLayer().identifier)
        self.warnings: list[str] = []
        self._said: set[str] = set()
        for w in warnings:
            self._warn(w)
        self.time_codes_per_second = float(stage.GetTimeCodesPerSecond())
        self.start_time_code = float(stage.GetStartTimeCode())
        self.end_time_code = float(stage.GetEndTimeCode())
        self.up_axis = str(UsdGeom.GetStageUpAxis(stage))
        self.meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
        self.strict = is_strict(strict)
        reader = MaterialReader(TextureCache(), self._warn, self.start_time_code, self.strict)
        with diagnostics(self._warn):
            contents = discover(stage, reader, self.start_time_code,
                                self.time_codes_per_second, self._warn)
        self._items = contents.items
        self._lights = contents.lights
        self.cameras: list[str] = contents.cameras
        self._auto: CameraState | None = None
        if not self.cameras:
            self._warn(f"stage {self.path} has no camera: rendering through an auto-framing "
                       f"camera (<auto>, {self.up_axis}-up, looking at the bounds from the front)")

    @classmethod
    def open(cls, path, strict: bool | None = None) -> "Scene":
        """Open a USD file; MinwarpError (naming the file) when it is missing or unreadable, or
        when loading strictly (``strict``, or an enclosing
        :func:`usd_plugin.loading.strict_loading`) and a sublayer, reference, payload or texture
        file is missing."""
        strict = is_strict(strict)
        stage, warnings = open_stage(path, strict)
        return cls(stage, path, warnings, strict)

    def _warn(self, message: str) -> None:
        if message not in self._said:
            self._said.add(message)
            self.warnings.append(message)

    # -- camera ---------------------------------------------------------------------------
    def resolve_camera(self, camera: str | None) -> str | None:
        """The camera prim path to render through; None means the auto-framing camera."""
        if camera is None:
            if len(self.cameras) == 1:
                return self.cameras[0]
            if not self.cameras:
                return None
            raise SceneError(
                f"stage {self.path} has {len(self.cameras)} cameras "
                f"({', '.join(self.cameras)}): pick one with --camera"
            )
        prim = self.stage.GetPrimAtPath(_absolute(camera)) if _absolute(camera) else None
        if not prim:
            raise SceneError(f"camera {camera} does not exist on stage {self.path}")
        if not prim.IsA(UsdGeom.Camera):
            kind = prim.GetTypeName() or "typeless prim"
            raise SceneError(f"{camera} is a {kind}, not a UsdGeom.Camera")
        return str(prim.GetPath())

    def camera_at(self, time: float, camera: str | None = None) -> CameraState:
        """The camera at ``time`` (frames); the auto-framing camera when the stage has none."""
        path = self.resolve_camera(camera)
        if path is None:
            return self._auto_camera()
        return camera_state(self.stage.GetPrimAtPath(path), float(time), self._warn)

    def _auto_camera(self) -> CameraState:
        """Computed once, from the world bounds of all items at the start time code."""
        if self._auto is None:
            t = self.start_time_code
            meshes = self._meshes(t, t)
            if not meshes:
                raise SceneError(f"{self.path}: no renderable geometry at time {t:g}")
            pts = np.concatenate([m.points for m in meshes])
            self._auto = auto_camera(pts.min(axis=0), pts.max(axis=0), self.up_axis)
        return self._auto

    # -- evaluation -----------------------------------------------------------------------
    def _meshes(self, time: float, base_time: float) -> list[MeshItem]:
        xf = UsdGeom.XformCache(Usd.TimeCode(time))
        out: list[MeshItem] = []
        for item in self._items:
            out.extend(item.evaluate(time, base_time, xf))
        return out

    def _lights_at(self, time: float) -> list[Light]:
        xf = UsdGeom.XformCache(Usd.TimeCode(time))
        out = []
        for prim in self._lights:
            if UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible:
                out.append(read_light(prim, time, xf))
        return out

    def snapshot(self, time: float, camera: str | None = None,
                 base_time: float | None = None) -> SceneSnapshot:
        """All render items, the camera and the lights at ``time`` (frames, may be fractional).

        ``base_time`` is the frame being rendered (velocities / accelerations are applied from
        the sample at or before it); default ``round(time)``. Raises SceneError for non-finite
        points, no renderable geometry, an unusable camera or changing topology.
        """
        time = float(time)
        base = float(round(time)) if base_time is None else float(base_time)
        with diagnostics(self._warn):
            cam = self.camera_at(time, camera)
            meshes = self._meshes(time, base)
            if not meshes:
                raise SceneError(f"{self.path}: no renderable geometry at time {time:g}")
            lights = self._lights_at(time)
        return SceneSnapshot(
            time=time, camera=cam, meshes=tuple(meshes), lights=tuple(lights),
            meters_per_unit=self.meters_per_unit, up_axis=self.up_axis,
            warnings=tuple(self.warnings),
        )

    def motion_sample_times(self, t0: float, t1: float, camera: str | None = None) -> list[float]:
        """Sorted authored sample times in [t0, t1] of everything that can move the image: the
        varying items (points, xforms, instancers, visibility) and the camera's xforms.

        Between two of them USD interpolates linearly, so motion can bend only there (the
        flow model puts its kinks at these times).
        """
        t0, t1 = sorted((float(t0), float(t1)))
        path = self.resolve_camera(camera)
        times: set[float] = set()
        for it in self._items:
            if it.varies:
                times |= it.sample_times(t0, t1)
        if path is not None:
            times |= xform_sample_times(self.stage.GetPrimAtPath(path), t0, t1)
        return sorted(t for t in times if t0 <= t <= t1)

    def has_motion(self, t0: float, t1: float, camera: str | None = None) -> bool:
        """Whether any item's world points or the camera's world_from_camera differ in [t0, t1].

        Compares the evaluations at t0, t1 and every authored sample time in between of the
        items that can vary (velocities count); items appearing or vanishing count as motion.
        """
        t0, t1 = sorted((float(t0), float(t1)))
        path = self.resolve_camera(camera)
        varying = [it for it in self._items if it.varies]
        times = sorted({t0, t1} | set(self.motion_sample_times(t0, t1, camera)))
        with diagnostics(self._warn):
            ref_cam = self.camera_at(t0, path).world_from_camera if path else None
            ref = self._varying_points(varying, t0)
            for t in times[1:]:
                if path and not np.array_equal(self.camera_at(t, path).world_from_camera, ref_cam):
                    return True
                pts = self._varying_points(varying, t)
                if pts.keys() != ref.keys():
                    return True
                if any(not np.array_equal(pts[k], ref[k]) for k in ref):
                    return True
        return False

    @staticmethod
    def _varying_points(items, time: float) -> dict[int, np.ndarray]:
        xf = UsdGeom.XformCache(Usd.TimeCode(time))
        out = {}
        for it in items:
            for m in it.evaluate(time, float(round(time)), xf):
                out[m.object_id] = m.points
        return out


def _absolute(path: str) -> Sdf.Path | None:
    """``path`` as an absolute prim path ('World/Cam' -> '/World/Cam'), or None if ill-formed."""
    ok = Sdf.Path.IsValidPathString(path)
    if not (ok[0] if isinstance(ok, tuple) else ok):
        return None
    p = Sdf.Path(path)
    p = p if p.IsAbsolutePath() else p.MakeAbsolutePath(Sdf.Path.absoluteRootPath)
    return p if p.IsPrimPath() else None
