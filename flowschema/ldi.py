"""The root layered depth image (paper §3.1) and its multi-part EXR file.

An :class:`Ldi` holds L layers of the root sample's pinhole image, front to back along each
primary ray. All per-pixel arrays have leading shape ``(L, H, W)``; row 0 is the top of the
image. Empty pixels of a layer have ``object_id == -1``, ``depth == inf`` and zeros elsewhere.

EXR layout (one part per layer, named ``layer0``, ``layer1``, ...; ZIP compressed):

========================  =======  =====================================================
channels                  type     meaning
========================  =======  =====================================================
R, G, B                   FLOAT    radiance, scene-linear Rec.709 (lin_rec709_scene)
A                         FLOAT    coverage: 1 where the layer has a surface, else 0
Z                         FLOAT    camera depth ``-z_camera``, scene units; inf if empty
P.X, P.Y, P.Z             FLOAT    world position, scene units
N.X, N.Y, N.Z             FLOAT    outward geometric normal, world space, unit
albedo.R, .G, .B          FLOAT    diffuse albedo, linear
objectId                  UINT     object id + 1 (0 = empty); ids index ``object_paths``
primId                    UINT     triangle index within the object
bary.u, bary.v            FLOAT    barycentrics: p = (1-u-v) p0 + u p1 + v p2
light<i>.E.R, .G, .B      FLOAT    light i's unshadowed irradiance (an area light: the whole light's)
light<i>.V                FLOAT    light i's visibility in [0, 1]
========================  =======  =====================================================

Every part's header carries ``minwarp:metadata`` (JSON): format version, resolution, root
time code, frame, the root camera, light prim paths and kinds, object prim paths, shading mode
and the scene file. Round trips are exact (float32 and uint32 are stored as they are).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from flowschema import exr_io
from usd_plugin.errors import MinwarpError
from usd_plugin.snapshot import CameraState

LDI_FORMAT_VERSION = 1


@dataclass
class Ldi:
    """Root LDI: L layers of (H, W) pixels, float32 unless stated."""

    color: np.ndarray  # (L, H, W, 3) radiance, linear
    depth: np.ndarray  # (L, H, W) camera depth, scene units, inf if empty
    position: np.ndarray  # (L, H, W, 3) world, scene units
    normal: np.ndarray  # (L, H, W, 3) world, unit, outward
    albedo: np.ndarray  # (L, H, W, 3) linear
    object_id: np.ndarray  # (L, H, W) int32, -1 if empty
    prim_id: np.ndarray  # (L, H, W) int32, triangle index in the object, -1 if empty
    bary: np.ndarray  # (L, H, W, 2)
    irradiance: np.ndarray  # (L, H, W, n_lights, 3) unshadowed, per light
    visibility: np.ndarray  # (L, H, W, n_lights) in [0, 1]
    camera: CameraState
    time: float  # USD time code of the root sample (shutter centre)
    frame: float  # the frame whose shutter interval this is
    light_paths: tuple[str, ...] = ()
    light_kinds: tuple[str, ...] = ()
    object_paths: tuple[str, ...] = ()
    shading: str = "lit"
    scene_path: str = ""
    extra: dict = field(default_factory=dict)  # JSON-able; "max_layers": the render's layer budget,
    # "guard_band": pixels rendered beyond the frame on each side (planner.guard)

    @property
    def max_layers(self) -> int:
        """The most surfaces the render kept per ray (``extra["max_layers"]``; the layer count for
        an LDI that does not say). A pixel with fewer covered layers saw every surface on its ray."""
        return max(int(self.extra.get("max_layers", self.layer_count)), self.layer_count)

    @property
    def guard_band(self) -> int:
        """Pixels this LDI extends beyond the output frame on each side (``extra["guard_band"]``,
        0 when absent): the LDI is ``(W + 2 g) x (H + 2 g)`` for a ``W x H`` frame, frame pixel
        ``(i, j)`` is LDI pixel ``(i + g, j + g)``, and ``camera`` is the widened camera
        (:func:`planner.camera.widen_camera`). Executor images of this LDI are cropped by g on
        every side before they are written (:func:`gpu.outputs.crop_guard_band`)."""
        return int(self.extra.get("guard_band", 0))

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width, height) in pixels of the output frame: the LDI without its guard band."""
        g = self.guard_band
        return self.width - 2 * g, self.height - 2 * g

    @property
    def layer_count(self) -> int:
        return int(self.depth.shape[0])

    @property
    def height(self) -> int:
        return int(self.depth.shape[1])

    @property
    def width(self) -> int:
        return int(self.depth.shape[2])

    @property
    def coverage(self) -> np.ndarray:
        """(L, H, W) bool: where each layer has a surface."""
        return self.object_id >= 0

    def metadata(self) -> dict:
        cam = asdict(self.camera)
        cam["world_from_camera"] = np.asarray(self.camera.world_from_camera).tolist()
        return {
            "format": "minwarp.ldi",
            "version": LDI_FORMAT_VERSION,
            "resolution": [self.width, self.height],
            "layers": self.layer_count,
            "time": self.time,
            "frame": self.frame,
            "camera": cam,
            "light_paths": list(self.light_paths),
            "light_kinds": list(self.light_kinds),
            "object_paths": list(self.object_paths),
            "shading": self.shading,
            "scene_path": self.scene_path,
            "extra": self.extra,
        }

    def write_exr(self, path) -> Path:
        """Write the multi-part EXR described in the module docstring (atomically)."""
        return exr_io.write_parts(path, self.exr_parts(), self.metadata())

    def exr_parts(self) -> list[tuple[str, dict[str, np.ndarray]]]:
        """The EXR parts ``[(layer<k>, {channel: (H, W) array})]`` of :meth:`write_exr`."""
        return [(f"layer{k}", self._layer_channels(k)) for k in range(self.layer_count)]

    def _layer_channels(self, k: int) -> dict[str, np.ndarray]:
        f = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
        ch = {}
        for i, c in enumerate("RGB"):
            ch[c] = f(self.color[k, ..., i])
            ch[f"albedo.{c}"] = f(self.albedo[k, ..., i])
        ch["A"] = f(self.coverage[k])
        ch["Z"] = f(self.depth[k])
        for i, c in enumerate("XYZ"):
            ch[f"P.{c}"] = f(self.position[k, ..., i])
            ch[f"N.{c}"] = f(self.normal[k, ..., i])
        ch["objectId"] = (self.object_id[k].astype(np.int64) + 1).astype(np.uint32)
        ch["primId"] = np.maximum(self.prim_id[k], 0).astype(np.uint32)
        ch["bary.u"] = f(self.bary[k, ..., 0])
        ch["bary.v"] = f(self.bary[k, ..., 1])
        for li in range(self.visibility.shape[-1]):
            for i, c in enumerate("RGB"):
                ch[f"light{li}.E.{c}"] = f(self.irradiance[k, ..., li, i])
            ch[f"light{li}.V"] = f(self.visibility[k, ..., li])
        return ch

    @classmethod
    def read_exr(cls, path) -> "Ldi":
        """Read a file written by :meth:`write_exr`; MinwarpError naming the file if it is not one."""
        parts, meta = exr_io.read_parts(path)
        return cls.from_parts(parts, meta, str(path))

    @classmethod
    def from_parts(cls, parts, meta: dict, where: str, unread: tuple[str, ...] = ()) -> "Ldi":
        """The LDI in EXR ``parts`` with header ``meta`` (:func:`flowschema.exr_io.read_parts`).

        ``unread``: fields of :data:`UNREAD_FIELDS` whose channels (:func:`unread_channels`) were
        not read (the replay needs none of them): each becomes a read-only array of zeros of
        its shape that holds no memory (stride 0).

        MinwarpError naming ``where`` for anything that is not an LDI of this format: a wrong
        format or version, missing parts, channels or header keys, parts of different sizes,
        and non-finite values where the format gives them no meaning (only an empty texel's
        depth may be infinite).
        """
        if meta.get("format") != "minwarp.ldi":
            raise MinwarpError(f"{where}: not a minwarp LDI file (format {meta.get('format')!r})")
        try:
            version = int(meta.get("version", 0))
        except (TypeError, ValueError):
            raise MinwarpError(f"{where}: LDI format version {meta.get('version')!r} is not a number") from None
        if version > LDI_FORMAT_VERSION:
            raise MinwarpError(
                f"{where}: LDI format version {meta['version']} is newer than this minwarp "
                f"supports ({LDI_FORMAT_VERSION}); upgrade minwarp"
            )
        if not parts:
            raise MinwarpError(f"{where}: the LDI file has no layers")
        try:
            n_lights = len(meta["light_paths"])
            layers = [_layer_arrays(ch, n_lights, unread) for _, ch in parts]
            shapes = {l["depth"].shape for l in layers}
            if len(shapes) != 1:
                raise MinwarpError(f"{where}: LDI layers differ in size ({sorted(shapes)})")
            stack = {k: (np.broadcast_to(v, (len(layers),) + v.shape) if k in unread else np.stack([l[k] for l in layers]))
                     for k, v in layers[0].items()}
            cam = dict(meta["camera"])
            cam["world_from_camera"] = np.asarray(cam["world_from_camera"], np.float64).reshape(4, 4)
            cam["clipping_range"] = tuple(float(v) for v in cam["clipping_range"])
            ldi = cls(
                **stack,
                camera=CameraState(**cam),
                time=float(meta["time"]),
                frame=float(meta["frame"]),
                light_paths=tuple(str(v) for v in meta["light_paths"]),
                light_kinds=tuple(str(v) for v in meta["light_kinds"]),
                object_paths=tuple(str(v) for v in meta["object_paths"]),
                shading=str(meta["shading"]),
                scene_path=meta["scene_path"],
                extra=dict(meta.get("extra", {})),
            )
        except KeyError as err:
            raise MinwarpError(f"{where}: LDI lacks {err.args[0]!r} (channel or header key)") from None
        except (TypeError, ValueError, AttributeError) as err:
            raise MinwarpError(f"{where}: malformed LDI header ({' '.join(str(err).split())})") from None
        _check_finite(ldi, where)
        _check_guard_band(ldi, where)
        return ldi


def _check_guard_band(ldi: "Ldi", where: str) -> None:
    """Refuse a guard band that is not a whole number of pixels >= 0 leaving a frame of >= 1 pixel."""
    g = ldi.extra.get("guard_band", 0)
    if isinstance(g, bool) or not isinstance(g, int) or g < 0 or min(ldi.frame_size) < 1:
        raise MinwarpError(f"{where}: guard_band {g!r} is not a whole number of pixels >= 0 that leaves a frame "
                           f"inside the {ldi.width}x{ldi.height} LDI")


def _check_finite(ldi: "Ldi", where: str) -> None:
    """Refuse NaN anywhere and infinities except the depth of empty texels (``+inf``)."""
    if not np.all(np.isfinite(ldi.camera.world_from_camera)) or not all(
            np.isfinite(v) for v in (ldi.time, ldi.frame, *ldi.camera.clipping_range)):
        raise MinwarpError(f"{where}: non-finite camera, time or frame in the LDI header")
    bad_depth = np.isnan(ldi.depth) | (np.isinf(ldi.depth) & ldi.coverage) | (~np.isinf(ldi.depth) & ~ldi.coverage)
    if bad_depth.any():
        k, y, x = np.argwhere(bad_depth)[0]
        what = "a covered" if ldi.coverage[k, y, x] else "an empty"
        raise MinwarpError(f"{where}: layer{k} depth Z is {ldi.depth[k, y, x]} at pixel ({x}, {y}) of {what} texel "
                           f"({int(bad_depth.sum())} texels): a covered texel's depth is finite, an empty one's infinite")
    for name in ("color", "position", "normal", "albedo", "bary", "irradiance", "visibility"):
        values = getattr(ldi, name)
        covered = ldi.coverage.reshape(ldi.coverage.shape + (1,) * (values.ndim - 3))
        bad = ~np.isfinite(values) & covered
        if bad.any():
            k, y, x = np.argwhere(bad)[0][:3]
            raise MinwarpError(f"{where}: layer{k} {name} is not finite at pixel ({x}, {y}) "
                               f"({int(bad.sum())} values)")


_UINT_CHANNELS = ("objectId", "primId")


UNREAD_FIELDS = {"position": ("P.X", "P.Y", "P.Z"), "normal": ("N.X", "N.Y", "N.Z"), "prim_id": ("primId",),
                 "bary": ("bary.u", "bary.v")}
"""The LDI fields a replay never reads (the executors shade from colour, albedo, depth, coverage
and the light channels; positions, normals and triangle ids serve the flow build), with their
EXR channels: 36 of the 68 bytes per layer-pixel of an LDI without lights."""


def unread_channels(fields) -> tuple[str, ...]:
    """EXR channel names of the :data:`UNREAD_FIELDS` ``fields``."""
    return tuple(c for f in fields for c in UNREAD_FIELDS[f])


def _layer_arrays(ch: dict[str, np.ndarray], n_lights: int, unread=()) -> dict[str, np.ndarray]:
    for name, values in ch.items():  # the EXR pixel types the format fixes (a corrupt header can change them)
        want = np.uint32 if name in _UINT_CHANNELS else np.float32
        if values.dtype != want:
            raise ValueError(f"channel {name} is {values.dtype}, the LDI format stores {np.dtype(want)}")
    obj = ch["objectId"].astype(np.int64) - 1
    empty = obj < 0
    h, w = obj.shape
    irr = np.zeros((h, w, n_lights, 3), np.float32)
    vis = np.zeros((h, w, n_lights), np.float32)
    for li in range(n_lights):
        for i, c in enumerate("RGB"):
            irr[..., li, i] = ch[f"light{li}.E.{c}"]
        vis[..., li] = ch[f"light{li}.V"]
    zeros = lambda dtype, *tail: np.broadcast_to(np.zeros((), dtype), (h, w) + tail)  # noqa: E731  (no memory)
    return {
        "color": np.stack([ch[c] for c in "RGB"], axis=-1),
        "depth": ch["Z"],
        "position": zeros(np.float32, 3) if "position" in unread else np.stack([ch[f"P.{c}"] for c in "XYZ"], axis=-1),
        "normal": zeros(np.float32, 3) if "normal" in unread else np.stack([ch[f"N.{c}"] for c in "XYZ"], axis=-1),
        "albedo": np.stack([ch[f"albedo.{c}"] for c in "RGB"], axis=-1),
        "object_id": obj.astype(np.int32),
        "prim_id": zeros(np.int32) if "prim_id" in unread else np.where(empty, -1, ch["primId"].astype(np.int64)).astype(np.int32),
        "bary": zeros(np.float32, 2) if "bary" in unread else np.stack([ch["bary.u"], ch["bary.v"]], axis=-1),
        "irradiance": irr,
        "visibility": vis,
    }
