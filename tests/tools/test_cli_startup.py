"""``minwarp --help`` starts without the heavy dependencies (issue 10: no fixed cost a user waits for)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("numba", "moderngl", "embreex", "pxr")

PROBE = """
import json, runpy, sys
sys.argv = ["minwarp", "--help"]
try:
    runpy.run_module("tools.cli", run_name="__main__")
except SystemExit as err:
    code = err.code
heavy = sorted({m.split(".")[0] for m in sys.modules} & set(%r))
print(json.dumps({"code": code, "heavy": heavy}))
""" % (HEAVY,)


def test_help_imports_neither_numba_gl_embree_nor_usd():
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    got = json.loads(lines[-1])
    assert got["code"] == 0
    assert got["heavy"] == []
    assert "minwarp" in done.stdout and "render" in done.stdout  # the help text was printed
