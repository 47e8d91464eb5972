"""numba compilation for every kernel of :mod:`gpu`: compiled once per machine, not per process.

``njit`` is :func:`numba.njit` with ``cache=True``: a kernel's machine code is kept on disk and
loaded in later processes (about 1 s for all of them instead of 12-44 s of compiling).

numba keys its cache by the *caller's* source file only: a cached kernel that calls a kernel of
another module (``gpu.competitors.forward`` calls ``gpu.cpu.accumulate``) is not recompiled when
the callee's module changes. So, unless the user set ``NUMBA_CACHE_DIR`` themselves, the cache
lives in a folder named by a hash of the sources of every kernel module and numba's version:
``$XDG_CACHE_HOME/minwarp/numba-<hash>`` (``~/.cache`` by default). Any edit of any kernel file
starts a fresh folder, and a user never runs stale machine code. Import this module before any
kernel module is imported (each kernel module imports ``njit`` from here, which guarantees it).
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import numba
from numba.core import config as _numba_config

KERNEL_MODULES = ("cpu.py", "warp.py", "competitors/forward.py", "competitors/grid.py", "competitors/quadtree.py",
                  "competitors/optimum.py")
"""Files of :mod:`gpu` (relative to the package) that define numba kernels: the cache key."""


def kernel_source_hash() -> str:
    """16 hex digits over the kernel modules' bytes and numba's version."""
    digest = hashlib.sha256(numba.__version__.encode())
    here = Path(__file__).parent
    for rel in KERNEL_MODULES:
        digest.update(rel.encode())
        digest.update((here / rel).read_bytes())
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """The on-disk kernel cache in use (``NUMBA_CACHE_DIR`` when the user set it)."""
    return Path(_numba_config.CACHE_DIR)


def _choose_cache_dir() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return  # the user's choice (numba read it at import)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    _numba_config.CACHE_DIR = str(base / "minwarp" / f"numba-{kernel_source_hash()}")


_choose_cache_dir()

njit = functools.partial(numba.njit, cache=True)
"""``numba.njit`` with the on-disk cache on; takes the same arguments (``parallel``, ``inline``...)."""
