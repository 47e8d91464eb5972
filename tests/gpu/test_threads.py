"""numba's OpenMP threads wait passively between parallel regions unless the user chose (gpu/cpu.py):
the spin count libgomp actually runs with, read from its OMP_DISPLAY_ENV=VERBOSE report in a fresh
interpreter (libgomp reports an unset policy as 'PASSIVE' too, but then spins 300000 times at every
barrier; an explicit PASSIVE spins 0 times)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROBE = """
import numpy as np, numba
from gpu.cpu import _request_flow
root = np.zeros((1, 64, 3), np.float32)
_request_flow(root, np.zeros((1, 64, 3), np.float32), np.ones(1, np.float32), np.ones((1, 64), bool),
              np.empty_like(root))
print("layer", numba.threading_layer())
"""


def _policy(user: str | None) -> tuple[str, str]:
    """(numba's threading layer, libgomp's GOMP_SPINCOUNT) in a child with OMP_WAIT_POLICY = user."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env.update(OMP_DISPLAY_ENV="VERBOSE", NUMBA_NUM_THREADS="2", PYTHONPATH=str(REPO))
    if user is not None:
        env["OMP_WAIT_POLICY"] = user
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    layer = next(ln.split()[1] for ln in done.stdout.splitlines() if ln.startswith("layer "))
    spin = next((ln.split("=")[1].strip().strip("'") for ln in done.stderr.splitlines()
                 if ln.strip().startswith("GOMP_SPINCOUNT")), "")
    return layer, spin


def test_openmp_threads_wait_passively_by_default():
    layer, spin = _policy(None)
    if layer != "omp":
        pytest.skip(f"numba runs on {layer!r} threads here, not OpenMP")
    assert spin == "0"


def test_the_users_wait_policy_is_kept():
    layer, spin = _policy("ACTIVE")
    if layer != "omp":
        pytest.skip(f"numba runs on {layer!r} threads here, not OpenMP")
    assert spin not in ("", "0")
