"""The one accessor of the runtime's GLSL (:mod:`gpu.runtime`): ``gpu/shaders/*.glsl`` with
``#include "name.glsl"`` resolved and ``#define``s injected.

- ``#include "file.glsl"`` (quotes, a path relative to the shaders folder) is replaced by the
  file's text, recursively; every file is included at most once (an include guard by name), a
  cycle or a missing file is a :class:`~usd_plugin.errors.MinwarpError` naming the including
  file and line.
- ``defines`` ({name: value}) become ``#define NAME value`` lines right after the ``#version``
  line (bool -> 0/1; float -> a repr that round-trips, with the ``LF`` double suffix when the
  name ends in ``_D``).
- A ``#line`` directive after each included chunk keeps the compiler's line numbers of the
  including file (GLSL ``#line`` takes numbers only).

Pure text, no GL: tested without a context (``tests/gpu/test_shader_loader.py``).
"""

from __future__ import annotations

import re
from pathlib import Path

from usd_plugin.errors import MinwarpError

SHADER_DIR = Path(__file__).resolve().parent / "shaders"

_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$')
_VERSION = re.compile(r"^\s*#\s*version\b")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def format_define(name: str, value) -> str:
    """``#define name value`` with GLSL spelling of Python values."""
    if not _NAME.match(str(name)):
        raise MinwarpError(f"shader define {name!r} is not a GLSL identifier")
    if isinstance(value, bool):
        text = "1" if value else "0"
    elif isinstance(value, int):
        text = str(int(value))
    elif isinstance(value, float):
        text = repr(float(value))
        if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
            text += ".0"
        if name.endswith("_D"):
            text += "LF"
    elif value is None:
        text = ""
    else:
        text = str(value)
    return f"#define {name} {text}".rstrip()


def _expand(path: Path, root: Path, seen: set[Path], stack: tuple[Path, ...]) -> list[str]:
    out: list[str] = []
    try:
        text = path.read_text()
    except OSError as err:
        raise MinwarpError(f"shader {path.name!r} cannot be read: {err}") from None
    for number, line in enumerate(text.splitlines(), start=1):
        m = _INCLUDE.match(line)
        if not m:
            out.append(line)
            continue
        target = (root / m.group(1)).resolve()
        where = f"{path.relative_to(root) if path.is_relative_to(root) else path}:{number}"
        if target in stack:
            raise MinwarpError(f"shader include cycle: {where} includes {m.group(1)!r} again")
        if not target.is_file():
            raise MinwarpError(f"shader include {m.group(1)!r} not found (included from {where}, searched {root})")
        if target in seen:
            continue
        seen.add(target)
        out.append(f"// begin {m.group(1)}")
        out.append("#line 1")
        out.extend(_expand(target, root, seen, stack + (target,)))
        out.append(f"// end {m.group(1)}")
        out.append(f"#line {number + 1}")
    return out


def source(name: str, defines: dict | None = None, root: Path | str | None = None) -> str:
    """The GLSL text of shader ``name`` (a file in ``root``, default :data:`SHADER_DIR`), includes
    resolved and ``defines`` injected after ``#version``. MinwarpError if it is missing, has no
    ``#version`` line, or an include is missing or cyclic."""
    root = Path(root).resolve() if root is not None else SHADER_DIR
    path = (root / name).resolve()
    if not path.is_file():
        raise MinwarpError(f"shader {name!r} not found in {root}")
    lines = _expand(path, root, {path}, (path,))
    try:
        at = next(i for i, line in enumerate(lines) if _VERSION.match(line))
    except StopIteration:
        raise MinwarpError(f"shader {name!r} has no #version line") from None
    block = [format_define(k, v) for k, v in (defines or {}).items()]
    if block:
        block.append(f"#line {at + 2}")
    return "\n".join(lines[: at + 1] + block + lines[at + 1:]) + "\n"


__all__ = ["SHADER_DIR", "source", "format_define"]
