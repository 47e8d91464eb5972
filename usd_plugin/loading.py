"""Opening a stage robustly: missing upstream files become warnings, not failures.

USD reports unresolvable sublayers, references and payloads as composition errors and prints
them as Tf warnings. Here they are trapped (``Tf.DiagnosticTrap``) and returned as one-line
warnings naming the file; any other Tf warning or error raised while loading or evaluating is
forwarded the same way, so nothing is printed behind the caller's back.

Strict loading (``--strict``, for farms that must not render a broken shot): a composition
error (missing sublayer, reference or payload) is a MinwarpError naming the stage and the
asset, and :class:`usd_plugin.scene.Scene` refuses missing or unreadable texture files the same
way. ``strict=None`` means "as the enclosing :func:`strict_loading` block says" (off outside
one), so a command can turn it on for everything it opens.
"""

from __future__ import annotations

import contextlib
import contextvars
from pathlib import Path
from typing import Callable, Iterator

from pxr import Tf, Usd

from .errors import MinwarpError

_COMPOSITION_REPORTER = "_ReportErrors"  # the Tf warnings that repeat the composition errors


def one_line(text: str, limit: int = 400) -> str:
    """Whitespace squashed to single spaces and cut to ``limit`` characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


@contextlib.contextmanager
def diagnostics(warn: Callable[[str], None], skip_composition: bool = False):
    """Trap Tf warnings / errors / statuses issued inside the block and pass them to ``warn``."""
    with Tf.DiagnosticTrap() as trap:
        try:
            yield
        finally:
            diags = list(trap.GetWarnings()) + list(trap.GetErrors())
            trap.Clear()
            for d in diags:
                if skip_composition and d.sourceFunction.endswith(_COMPOSITION_REPORTER):
                    continue
                warn(one_line(d.commentary))


_STRICT = contextvars.ContextVar("minwarp_strict_loading", default=False)


@contextlib.contextmanager
def strict_loading(on: bool = True) -> Iterator[None]:
    """Inside the block, stages opened with ``strict=None`` load strictly (module doc)."""
    token = _STRICT.set(bool(on))
    try:
        yield
    finally:
        _STRICT.reset(token)


def is_strict(strict: bool | None = None) -> bool:
    """``strict`` itself, or for None whether an enclosing :func:`strict_loading` block is on."""
    return _STRICT.get() if strict is None else bool(strict)


def _error_text(err: Exception) -> str:
    """The quoted message of a Tf.ErrorException, or its text."""
    text = one_line(str(err))
    if ": '" in text:
        text = text.rsplit(": '", 1)[1].rstrip("'")
    return text


def open_stage(path, strict: bool | None = None) -> tuple[Usd.Stage, list[str]]:
    """Open ``path`` with all payloads loaded; returns (stage, load-time warnings).

    Raises MinwarpError (one line naming the file) when the file is missing, is not a file or
    cannot be read as a USD layer; and, when loading strictly (:func:`is_strict`), when the
    stage has composition errors (the first one quoted, naming the layer, prim and asset).
    """
    p = Path(path)
    if not p.exists():
        raise MinwarpError(f"{p}: no such file")
    if not p.is_file():
        raise MinwarpError(f"{p}: not a file")
    key = _stage_key(p, is_strict(strict))
    if _last_opened and _last_opened[0] == key:
        return _last_opened[1], list(_last_opened[2])
    stage, warnings = _open(p, strict)
    _last_opened[:] = [key, stage, list(warnings)]
    return stage, warnings


#: the stage :func:`open_stage` opened last, [key, stage, warnings]: a command that opens the same
#: unchanged file again (each frame of ``--frames``, the render settings before the shot) reuses it
_last_opened: list = []


def _stage_key(p: Path, strict: bool) -> tuple:
    st = p.stat()
    return (str(p.resolve()), st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size, strict)


def _open(p: Path, strict: bool | None) -> tuple[Usd.Stage, list[str]]:
    warnings: list[str] = []
    stage, why = None, ""
    listed = hasattr(Usd.Stage, "GetCompositionErrors")  # else keep the Tf warnings instead
    with diagnostics(warnings.append, skip_composition=listed):
        try:
            stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
        except Tf.ErrorException as err:
            why = _error_text(err)
    if stage is None:
        raise MinwarpError(f"{p}: cannot open as a USD stage ({why or 'unreadable'})")
    composition = [one_line(e) for e in stage.GetCompositionErrors()] if listed else []
    if is_strict(strict):
        broken = composition or warnings  # without the list, every load-time warning counts
        if broken:
            more = f" (and {len(broken) - 1} more)" if len(broken) > 1 else ""
            raise MinwarpError(f"{p}: --strict: {one_line(broken[0], 300)}{more}")
    return stage, _unique(composition + warnings)


def _unique(lines: list[str]) -> list[str]:
    seen: set[str] = set()
    return [x for x in lines if not (x in seen or seen.add(x))]
