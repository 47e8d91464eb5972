"""Multi-part OpenEXR side-cars: exact round trips of named float/half/uint channels.

Each part has a name and a dict of 2-D channels ``(H, W)`` whose NumPy dtype sets the EXR
pixel type (float32 → FLOAT, float16 → HALF, uint32 → UINT). Header values that are not EXR
standard attributes are stored as strings (JSON for structured metadata). :func:`write_parts`
writes atomically (:mod:`flowschema.atomic`), so a reader never sees half a file;
:func:`encode_parts` writes in place, for callers that commit several files together.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import OpenEXR

from flowschema.atomic import write_atomically
from flowschema.captured import captured_output
from usd_plugin.errors import MinwarpError

COMPRESSION = {"zip": OpenEXR.ZIP_COMPRESSION, "none": OpenEXR.NO_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION}
_DTYPES = (np.float32, np.float16, np.uint32)


def write_parts(path, parts: list[tuple[str, dict[str, np.ndarray]]], metadata: dict, compression="zip") -> Path:
    """Write parts ``[(name, {channel: (H, W) array})]`` with ``metadata`` (JSON) in every header."""
    return write_atomically(path, lambda tmp: encode_parts(tmp, parts, metadata, compression))


def encode_parts(path, parts: list[tuple[str, dict[str, np.ndarray]]], metadata: dict, compression="zip") -> None:
    """:func:`write_parts`'s file, written in place at ``path``; MinwarpError when OpenEXR fails."""
    meta = json.dumps({**metadata, HEADER_DIGEST: _header_digest(metadata)}, sort_keys=True)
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
    try:
        OpenEXR.File(exr_parts).write(str(path))
    except (RuntimeError, OSError) as err:  # OpenEXR raises RuntimeError on a full disk
        raise MinwarpError(f"{path}: OpenEXR could not write the file ({' '.join(str(err).split())})") from None


def read_parts(path, skip=(), visit=None) -> tuple[list[tuple[str, dict[str, np.ndarray]]], dict]:
    """Inverse of :func:`write_parts`: (parts, metadata). MinwarpError for a missing / bad file.

    ``skip``: channel names not returned (in any part): their pixels are dropped as soon as the
    file is decoded, so they cost memory only while it is read. ``visit(parts, metadata)``, if
    given, sees every channel first (e.g. to hash the file's pixels, :func:`flowschema.usd_io.content_id`).
    Channels are the decoder's own arrays (no copy).

    OpenEXR's Python binding reads a truncated or corrupt file "successfully", printing
    ``Warning: Exception raised reading pixel data`` and the library's own error lines instead
    of raising. Those lines are captured here: any of them makes the file unreadable, with the
    first one in the message and nothing on the terminal.
    """
    parts, meta = _read(Path(path), header_only=False)
    if visit is not None:
        visit(parts, meta)
    if skip:
        skip = set(skip)
        parts = [(name, {k: v for k, v in ch.items() if k not in skip}) for name, ch in parts]
    return parts, meta


def _read(path: Path, header_only: bool) -> tuple[list, dict]:
    if path.is_dir():
        raise MinwarpError(f"{path}: is a folder, not an OpenEXR file")
    if not path.is_file():
        raise MinwarpError(f"{path}: no such file")
    with captured_output() as said:
        try:
            f = OpenEXR.File(str(path), separate_channels=True, header_only=header_only)
            parts = [] if header_only else [(p.name(), {k: np.asarray(c.pixels) for k, c in p.channels.items()})
                                            for p in f.parts]
            raw = f.parts[0].header.get("minwarp:metadata") if f.parts else None
            error = None
        except Exception as err:  # OpenEXR raises plain RuntimeError / IOError
            error = " ".join(str(err).split())
    complaint = next((line.strip() for line in said() if line.strip()), None)
    if error is not None or complaint is not None:
        detail = (complaint or error).replace(str(path) + ": ", "").removeprefix("Warning: ")
        raise MinwarpError(f"{path}: not a readable OpenEXR file ({detail[:200]})")
    if raw is None:
        raise MinwarpError(f"{path}: no 'minwarp:metadata' attribute: not written by minwarp")
    if not isinstance(raw, (str, bytes)):  # a corrupt attribute type reads as OpenEXR's OpaqueAttribute
        raise MinwarpError(f"{path}: 'minwarp:metadata' is a {type(raw).__name__}, not text")
    try:
        meta = json.loads(raw)
    except ValueError as err:
        raise MinwarpError(f"{path}: 'minwarp:metadata' is not JSON ({err})") from None
    if not isinstance(meta, dict):
        raise MinwarpError(f"{path}: 'minwarp:metadata' is a {type(meta).__name__}, not a JSON object")
    stored = meta.pop(HEADER_DIGEST, None)
    if stored is not None and stored != _header_digest(meta):
        raise MinwarpError(f"{path}: 'minwarp:metadata' does not match its digest: the header is corrupt")
    return parts, meta


def read_metadata(path) -> dict:
    """The ``minwarp:metadata`` of a file :func:`write_parts` wrote, from its header alone (no
    pixels are read); the same checks and errors as :func:`read_parts`."""
    return _read(Path(path), header_only=True)[1]


HEADER_DIGEST = "minwarp:headerDigest"
"""Key of the metadata's own digest in ``minwarp:metadata``: pixels are guarded by the ZIP
stream's checksum, the JSON header by this (a flipped digit in a camera matrix still parses)."""


def _header_digest(metadata: dict) -> str:
    text = json.dumps(metadata, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
