"""Opening a stage robustly: missing upstream files become warnings, not failures.

USD reports unresolvable sublayers, references and payloads as composition errors and prints
them as Tf warnings. Here they are trapped (``Tf.DiagnosticTrap``) and returned as one-line
warnings naming the file; any other Tf warning or error raised while loading or evaluating is
forwarded the same way, so nothing is printed behind the caller's back.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Callable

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


def _error_text(err: Exception) -> str:
    """The quoted message of a Tf.ErrorException, or its text."""
    text = one_line(str(err))
    if ": '" in text:
        text = text.rsplit(": '", 1)[1].rstrip("'")
    return text


def open_stage(path) -> tuple[Usd.Stage, list[str]]:
    """Open ``path`` with all payloads loaded; returns (stage, load-time warnings).

    Raises MinwarpError (one line naming the file) when the file is missing, is not a file or
    cannot be read as a USD layer.
    """
    p = Path(path)
    if not p.exists():
        raise MinwarpError(f"{p}: no such file")
    if not p.is_file():
        raise MinwarpError(f"{p}: not a file")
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
    if listed:
        warnings = [one_line(e) for e in stage.GetCompositionErrors()] + warnings
    return stage, _unique(warnings)


def _unique(lines: list[str]) -> list[str]:
    seen: set[str] = set()
    return [x for x in lines if not (x in seen or seen.add(x))]
