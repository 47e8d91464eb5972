"""The render items of a USD stage at one time code (paper §3.1: the input scene).

A :class:`SceneSnapshot` is what the planner and the ground-truth ray tracer see: world-space
triangles, the camera, the lights, all evaluated at one (possibly sub-frame) USD time code.
It holds plain NumPy arrays, no USD objects, so it can be pickled and compared.

Frames and units
----------------
- World space is the stage's world space, in scene units (``metersPerUnit`` says what a unit is).
- Camera space is USD's: the camera looks down -Z, +Y is up, +X is right.
- Screen space is pixels: x to the right, y down, pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)``.
- Colours are scene-linear Rec.709 RGB.

Topology (triangle count and order, ``face_index``) of an item is the same at every time code of
one :class:`~usd_plugin.scene.Scene`, so a surface point given as (object id, triangle id,
barycentrics) can be re-evaluated at any time (paper §4.2.1, object motion flow).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraState:
    """A ``UsdGeom.Camera`` at one time code, lengths converted to scene units.

    USD stores ``focalLength`` and the apertures in tenths of a scene unit; here they are already
    divided by 10. The horizontal aperture sets the horizontal field of view; the vertical field
    of view follows from the image aspect ratio (:meth:`vertical_aperture_for`).
    """

    prim_path: str
    world_from_camera: np.ndarray  # (4, 4) float64, column-vector convention: p_w = M @ p_c
    focal_length: float  # scene units
    horizontal_aperture: float  # scene units
    vertical_aperture: float  # scene units (as authored; see vertical_aperture_for)
    horizontal_aperture_offset: float = 0.0  # scene units
    vertical_aperture_offset: float = 0.0  # scene units
    clipping_range: tuple[float, float] = (1.0, 1.0e6)  # scene units, (near, far)
    f_stop: float = 0.0  # 0 means a pinhole: no depth of field
    focus_distance: float = 0.0  # scene units, distance of the planar focal plane
    shutter_open: float = 0.0  # frames, relative to the frame being rendered
    shutter_close: float = 0.0  # frames, relative to the frame being rendered

    @property
    def lens_radius(self) -> float:
        """Thin-lens aperture radius in scene units: ``focal_length / (2 f_stop)``; 0 for a pinhole."""
        if self.f_stop <= 0.0:
            return 0.0
        return self.focal_length / (2.0 * self.f_stop)

    def vertical_aperture_for(self, width: int, height: int) -> float:
        """Vertical aperture (scene units) that fits the horizontal one to a ``width x height`` image."""
        return self.horizontal_aperture * float(height) / float(width)

    @property
    def camera_from_world(self) -> np.ndarray:
        """(4, 4) float64 inverse of :attr:`world_from_camera`."""
        return np.linalg.inv(self.world_from_camera)


@dataclass(frozen=True)
class Texture:
    """A diffuse-colour texture (``UsdUVTexture``) decoded to scene-linear RGB.

    ``image`` is (h, w, 3) float32, row 0 is the top of the image (uv v = 1). The sampled colour
    is ``image(uv) * scale + bias`` with bilinear filtering and the given wrap modes.
    """

    path: str
    image: np.ndarray  # (h, w, 3) float32, scene-linear
    wrap_s: str = "repeat"  # 'repeat' | 'clamp' | 'mirror' | 'black'
    wrap_t: str = "repeat"
    scale: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))  # (3,) float32
    bias: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))  # (3,) float32


@dataclass(frozen=True)
class Dielectric:
    """A glass-like material (paper §4.2.3): UsdPreviewSurface ``opacity`` < 1 with ``ior``.

    ``ior`` is the index of refraction n_d at 587.56 nm; ``abbe`` the Abbe number V_d of its
    dispersion (``minwarp:abbeNumber``; 0 = none). Both dimensionless.
    """

    material_path: str
    ior: float
    abbe: float = 0.0


@dataclass(frozen=True)
class MeshItem:
    """One render item: a triangulated surface in world space at the snapshot's time.

    Implicit prims are tessellated, n-gons triangulated, PointInstancer instances and native
    instances expanded into their own items. Winding is made counter-clockwise seen from the
    front (``orientation = leftHanded`` is flipped), so ``cross(p1 - p0, p2 - p0)`` is the outward
    geometric normal.
    """

    prim_path: str  # the gprim; instances get a suffix such as '[instance 3]'
    object_id: int  # stable across time codes within one Scene
    points: np.ndarray  # (N, 3) float64, world space, scene units
    triangles: np.ndarray  # (M, 3) int32, indices into points
    face_index: np.ndarray  # (M,) int32, the authored face each triangle came from
    corner_colors: np.ndarray  # (M, 3, 3) float32, scene-linear albedo at each triangle corner
    corner_uvs: np.ndarray | None = None  # (M, 3, 2) float32, texture coordinates, if textured
    texture: Texture | None = None  # when set, albedo = texture(uv) instead of corner_colors
    material_path: str | None = None  # the bound UsdShade.Material, if any
    dielectric: Dielectric | None = None  # a refracting material (caustics); None: diffuse

    @property
    def triangle_count(self) -> int:
        return int(self.triangles.shape[0])


@dataclass(frozen=True)
class Light:
    """A UsdLux light at one time code.

    ``radiance`` is the emitted radiance ``intensity * 2**exposure * color`` (times the
    colour-temperature tint when enabled); when ``normalize`` is on it is already divided by the
    light's world-space area (rect, disk, sphere surface), so the power no longer depends on size.
    For a ``distant`` light it is the irradiance on a surface facing the light (as Hydra Storm
    treats ``intensity``), whatever ``angle`` is; ``angle`` only sets the soft-shadow cone.

    Local frame (USD): rect and disk lights emit towards -Z from the XY plane, a distant light
    shines along -Z, a sphere light sits at the origin.
    """

    prim_path: str
    kind: str  # 'distant' | 'sphere' | 'rect' | 'disk' | 'dome'
    radiance: np.ndarray  # (3,) float64
    world_from_light: np.ndarray  # (4, 4) float64, scale included
    width: float = 0.0  # rect: local X extent, before world_from_light's scale
    height: float = 0.0  # rect: local Y extent
    radius: float = 0.0  # sphere / disk, local units
    angle: float = 0.0  # distant: full angular diameter in degrees
    treat_as_point: bool = False  # sphere: UsdLux treatAsPoint
    normalize: bool = False

    @property
    def is_area(self) -> bool:
        """Whether the light has extent that soft shadows sample (light_u, light_v)."""
        if self.kind == "rect":
            return self.width > 0.0 and self.height > 0.0
        if self.kind == "disk":
            return self.radius > 0.0
        if self.kind == "sphere":
            return self.radius > 0.0 and not self.treat_as_point
        if self.kind == "distant":
            return self.angle > 0.0
        return False


@dataclass(frozen=True)
class SceneSnapshot:
    """All render items of a stage at one time code."""

    time: float  # USD time code (frames), may be fractional
    camera: CameraState
    meshes: tuple[MeshItem, ...]
    lights: tuple[Light, ...]
    meters_per_unit: float = 0.01
    up_axis: str = "Y"
    warnings: tuple[str, ...] = ()

    @property
    def triangle_count(self) -> int:
        return sum(m.triangle_count for m in self.meshes)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World-space (lo, hi) corners, (3,) float64 each, of all mesh points."""
        pts = np.concatenate([m.points for m in self.meshes], axis=0)
        return pts.min(axis=0), pts.max(axis=0)
