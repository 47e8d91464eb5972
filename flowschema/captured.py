"""What C++ libraries print while minwarp reads untrusted files, kept off the user's terminal.

OpenEXR and USD report corrupt input partly by printing (``Warning: Exception raised reading
pixel data``, ``EXR_ERR_CORRUPT_CHUNK``, usda parser warnings) rather than by failing. A reader
runs such calls inside :func:`captured_output` and turns what was said into its one-line error.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile


@contextlib.contextmanager
def captured_output():
    """Capture what C++ and Python print on stdout / stderr inside the block.

    Yields a callable returning the captured lines. File descriptors 1 and 2 are redirected
    to a temporary file (OpenEXR writes there from C++), and ``sys.stdout`` / ``sys.stderr``
    with them (the binding's Python-level warnings).
    """
    sys.stdout.flush()
    sys.stderr.flush()
    lines: list[str] = []
    py = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as sink:
        saved = [os.dup(1), os.dup(2)]
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            with contextlib.redirect_stdout(py), contextlib.redirect_stderr(py):
                yield lambda: lines
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            lines.extend(py.getvalue().splitlines())
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())
