"""Multi-part OpenEXR side-cars: exact round trips of named float/half/uint channels.

Each part has a name and a dict of 2-D channels ``(H, W)`` whose NumPy dtype sets the EXR
pixel type (float32 → FLOAT, float16 → HALF, uint32 → UINT). Header values that are not EXR
standard attributes are stored as strings (JSON for structured metadata). Files are written to
a temporary name beside the target and renamed into place, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR

from usd_plugin.errors import MinwarpError

COMPRESSION = {"zip": OpenEXR.ZIP_COMPRESSION, "none": OpenEXR.NO_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION}
_DTYPES = (np.float32, np.float16, np.uint32)


def write_parts(path, parts: list[tuple[str, dict[str, np.ndarray]]], metadata: dict, compression="zip") -> Path:
    """Write parts ``[(name, {channel: (H, W) array})]`` with ``metadata`` (JSON) in every header."""
    path = Path(path)
    meta = json.dumps(metadata, sort_keys=True)
    exr_parts = []
    for name, channels in parts:
        header = {
            "compression": COMPRESSION[compression],
            "type": OpenEXR.scanlineimage,
            "minwarp:metadata": meta,
        }
        chans = {}
        for cname, arr in channels.items():
            arr = np.ascontiguousarray(arr)
            if arr.dtype.type not in _DTYPES:
                raise TypeError(f"channel {cname}: dtype {arr.dtype} is not float32/float16/uint32")
            chans[cname] = arr
        exr_parts.append(OpenEXR.Part(header, chans, name))
    atomic_write(path, lambda tmp: OpenEXR.File(exr_parts).write(str(tmp)))
    return path


def read_parts(path) -> tuple[list[tuple[str, dict[str, np.ndarray]]], dict]:
    """Inverse of :func:`write_parts`: (parts, metadata). MinwarpError for a missing / bad file."""
    path = Path(path)
    if not path.is_file():
        raise MinwarpError(f"{path}: no such file")
    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        parts = [(p.name(), {k: np.array(c.pixels) for k, c in p.channels.items()}) for p in f.parts]
        raw = f.parts[0].header.get("minwarp:metadata")
    except Exception as err:  # OpenEXR raises plain RuntimeError / IOError
        raise MinwarpError(f"{path}: not a readable OpenEXR file ({err})") from None
    if raw is None:
        raise MinwarpError(f"{path}: no 'minwarp:metadata' attribute: not written by minwarp")
    return parts, json.loads(raw)


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then rename the temporary file onto ``path``; clean up on failure."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="." + path.stem + ".tmp-", suffix=path.suffix, dir=path.parent)
    except OSError as err:
        raise MinwarpError(f"{path}: cannot write here ({err.strerror or err})") from None
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
