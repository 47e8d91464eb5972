"""Frame ranges and numbered paths, in the syntaxes render farms and compositors use.

Ranges (``--frames``), a comma list of items, each one of
    ``1001``            one frame
    ``1001-1100``       an inclusive range (fileseq syntax, as Nuke, Deadline and Tractor write it);
                        ``x2`` steps by 2, ``y2`` is its complement, ``:2`` staggers (fileseq)
    ``1001:1100x2``     USD's frame spec (``usdrecord --frames``), read by
                        ``UsdUtils.TimeCodeRange.CreateFromFrameSpec``
Frames keep the order written, repeats dropped; they must be whole numbers (files are numbered).

Numbered paths: a frame token in the *file name* is replaced by the frame number,
    ``####``            one ``#`` per digit, as Nuke and Houdini (not fileseq's four digits per ``#``)
    ``%04d`` / ``%d``   printf style
    ``$F4`` / ``$F``    Houdini style
zero-padded to the token's width; a negative frame keeps its sign in front of the padding
(``-001`` for ``####``). A path without a token is used as it is for a single frame.
"""

from __future__ import annotations

import re
from pathlib import Path

from usd_plugin.errors import MinwarpError

#: the frame tokens of a file name: a run of '#', %0Nd / %d, $FN / $F
_TOKEN = re.compile(r"#+|%(0?\d*)d|\$F(\d*)")
_USD_SPEC = re.compile(r"^-?\d+(\.\d*)?:-?\d+(\.\d*)?(x-?\d*\.?\d+)?$")
_MOST_FRAMES = 1_000_000


def parse_frames(text: str) -> tuple[int, ...]:
    """The frames of a ``--frames`` value (module doc), in the order written, repeats dropped."""
    import fileseq
    from pxr import UsdUtils

    spec = str(text).strip()
    if not spec:
        raise MinwarpError("--frames: empty frame range")
    frames: list[float] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            raise MinwarpError(f"--frames {spec}: empty item between commas")
        if _USD_SPEC.match(item):
            r = UsdUtils.TimeCodeRange.CreateFromFrameSpec(item)
            if not r.IsValid():
                raise MinwarpError(f"--frames {spec}: '{item}' is not a valid USD frame spec (START:END[xSTRIDE])")
            values = [t.GetValue() for t in _bounded(r, spec)]
        else:
            try:
                fs = fileseq.FrameSet(item)
            except (fileseq.ParseException, ValueError, fileseq.MaxSizeException) as err:
                raise MinwarpError(f"--frames {spec}: '{item}' is not a frame range "
                                   "(expected F, A-B[xS] or A:B[xS], comma separated)") from None
            if len(fs) > _MOST_FRAMES:
                raise MinwarpError(f"--frames {spec}: more than {_MOST_FRAMES} frames")
            values = list(fs)
        frames.extend(values)
    out: list[int] = []
    seen: set[int] = set()
    for f in frames:
        if float(f) != int(f):
            raise MinwarpError(f"--frames {spec}: frame {f:g} is not a whole number (numbered files need whole frames)")
        if abs(f) > 1e9:
            raise MinwarpError(f"--frames {spec}: frame {f:g} is out of range (|frame| <= 1e9)")
        if int(f) not in seen:
            seen.add(int(f))
            out.append(int(f))
    if len(out) > _MOST_FRAMES:
        raise MinwarpError(f"--frames {spec}: more than {_MOST_FRAMES} frames")
    return tuple(out)


def has_frame_token(path) -> bool:
    """Whether the file name of ``path`` holds a frame token (``####``, ``%04d``, ``$F4``)."""
    return frame_token(Path(path).name) is not None


def frame_token(name: str) -> re.Match | None:
    """The first frame token of a file name (a match: ``start()``, ``end()``, ``group(0)``)."""
    return _TOKEN.search(name)


def frame_path(path, frame: int) -> Path:
    """``path`` with the frame token of its file name replaced by ``frame`` (module doc); ``path``
    itself when it has none. A token in a folder name, or two tokens, is an error."""
    p = Path(path)
    if _TOKEN.search(str(p.parent)):
        raise MinwarpError(f"{p}: the frame token belongs in the file name, not the folder")
    tokens = list(_TOKEN.finditer(p.name))
    if not tokens:
        return p
    if len(tokens) > 1:
        raise MinwarpError(f"{p}: more than one frame token in the file name")
    m = tokens[0]
    return p.with_name(p.name[: m.start()] + format_frame(frame, token_width(m.group(0))) + p.name[m.end():])


def token_width(token: str) -> int:
    """Digits of a frame token: ``####`` 4, ``%04d`` 4, ``%d`` 1, ``$F4`` 4, ``$F`` 1."""
    if token.startswith("#"):
        return len(token)
    digits = re.sub(r"\D", "", token)
    return int(digits) if digits else 1


def format_frame(frame: int, width: int) -> str:
    """``frame`` zero-padded to ``width`` digits, the sign in front (``-001``), as Nuke writes it."""
    frame = int(frame)
    return ("-" if frame < 0 else "") + f"{abs(frame):0{max(1, width - (frame < 0))}d}"


def _bounded(r, spec: str):
    count = 0
    for t in r:
        count += 1
        if count > _MOST_FRAMES:
            raise MinwarpError(f"--frames {spec}: more than {_MOST_FRAMES} frames")
        yield t
