"""A shot: one USD stage, one camera, one frame, and the user's camera overrides.

:class:`Shot` answers the questions the planner and the reference renderer ask of a scene
(``camera_at``, ``snapshot``, ``has_motion``) with ``--fstop`` / ``--focus-distance`` applied,
so every command means the same thing by them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from usd_plugin.errors import MinwarpError
from usd_plugin.scene import Scene
from usd_plugin.snapshot import CameraState, SceneSnapshot

#: largest |frame| accepted: float64 time codes there are spaced 1.2e-7 frames apart, so shutter
#: offsets and sub-frame samples keep ~1e-7 frame precision; 1e300 + 0.5 would be 1e300
MAX_FRAME = 1.0e9


@dataclass
class Shot:
    scene: Scene
    camera: str | None
    frame: float
    fstop: float | None = None
    focus_distance: float | None = None
    #: (frame width, frame height, guard) in pixels: every camera this shot returns is widened by
    #: ``guard`` pixels on each side of that frame (:func:`planner.camera.widen_camera`); None: the frame
    guard_band: tuple[int, int, float] | None = None

    @classmethod
    def open(cls, path, camera=None, frame=None, fstop=None, focus_distance=None, strict=None) -> "Shot":
        """Open the stage, resolve the camera (errors list the cameras) and the frame.

        ``strict`` (None: as an enclosing :func:`usd_plugin.loading.strict_loading` says, which
        ``--strict`` sets around the whole command in :func:`tools.cli.main`): a missing sublayer,
        reference, payload or texture is an error.
        """
        if fstop is not None and not (math.isfinite(fstop) and fstop >= 0.0):
            raise MinwarpError(f"--fstop {fstop}: must be a finite number >= 0 (0 = pinhole)")
        if focus_distance is not None and not (math.isfinite(focus_distance) and focus_distance > 0.0):
            raise MinwarpError(f"--focus-distance {focus_distance}: must be a finite number > 0 scene units")
        if frame is not None:
            check_frame(frame, "--frame")
        scene = Scene.open(path, strict)
        cam = scene.resolve_camera(camera)
        shot = cls(scene, cam, default_frame(scene) if frame is None else float(frame), fstop, focus_distance)
        shot.camera_at(shot.frame)  # the camera's errors and warnings ("scale removed") now, with the others
        return shot

    def camera_at(self, time: float, camera: str | None = None) -> CameraState:
        return self._override(self.scene.camera_at(time, self.camera))

    def snapshot(self, time: float, camera: str | None = None, base_time: float | None = None) -> SceneSnapshot:
        snap = self.scene.snapshot(time, self.camera, base_time=self.frame if base_time is None else base_time)
        return dataclasses.replace(snap, camera=self._override(snap.camera))

    def guarded(self, width: int, height: int, guard: float) -> "Shot":
        """This shot seen through the camera widened by ``guard`` pixels on each side of a
        ``width x height`` frame (what the root LDI and its flow are rendered with, see
        :mod:`planner.guard`); ``guard == 0``: the shot itself."""
        return self if guard == 0 else dataclasses.replace(self, guard_band=(int(width), int(height), guard))

    def for_ldi(self, ldi) -> "Shot":
        """This shot as the flow of ``ldi`` needs it: widened by the LDI's guard band
        (``ldi.guard_band`` pixels around its ``ldi.frame_size`` frame)."""
        return self.guarded(*ldi.frame_size, ldi.guard_band)

    def has_motion(self, t0: float, t1: float, camera: str | None = None) -> bool:
        return self.scene.has_motion(t0, t1, self.camera)

    def motion_sample_times(self, t0: float, t1: float, camera: str | None = None) -> list[float]:
        return self.scene.motion_sample_times(t0, t1, self.camera)

    def _override(self, cam: CameraState) -> CameraState:
        changes = {}
        if self.fstop is not None:
            changes["f_stop"] = float(self.fstop)
        if self.focus_distance is not None:
            changes["focus_distance"] = float(self.focus_distance)
        cam = dataclasses.replace(cam, **changes) if changes else cam
        if cam.f_stop > 0.0 and cam.focus_distance <= 0.0:
            raise MinwarpError(
                f"{cam.prim_path}: fStop {cam.f_stop} needs a focusDistance > 0 (got {cam.focus_distance}); "
                "set --focus-distance"
            )
        if self.guard_band is not None:
            from planner.camera import widen_camera

            cam = widen_camera(cam, *self.guard_band)
        return cam


def check_frame(frame: float, what: str) -> float:
    """``frame`` as a float; MinwarpError naming ``what`` unless finite with ``|frame| <= MAX_FRAME``."""
    try:
        value = float(frame)
    except (TypeError, ValueError):
        raise MinwarpError(f"{what} {frame!r}: must be a number (a time code)") from None
    if not (math.isfinite(value) and abs(value) <= MAX_FRAME):
        raise MinwarpError(
            f"{what} {value:g}: must be a finite time code with |frame| <= {MAX_FRAME:g} "
            "(beyond it sub-frame shutter times lose their precision)"
        )
    return value


def default_frame(scene: Scene) -> float:
    """The frame a shot renders by default: the root layer's ``minwarp:frame``, else the start time code."""
    data = scene.stage.GetRootLayer().customLayerData or {}
    if "minwarp:frame" in data:
        return check_frame(data["minwarp:frame"], f"{scene.path}: customLayerData minwarp:frame =")
    return check_frame(scene.start_time_code, f"{scene.path}: startTimeCode =")
