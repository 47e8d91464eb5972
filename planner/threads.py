"""How the planner runs its NumPy work on threads: single-threaded BLAS inside, a small pool outside.

The planner's products are thin (``(candidates x n_d, K) @ (K, pixels)`` with K ~ 13): one BLAS
thread runs each at full speed, while OpenBLAS's own worker threads, spinning for work on a
machine whose cores are busy, made them 5-20x slower (measured in :mod:`planner.bounds`). So the
planner splits its pixels into ranges (:func:`split_range`), runs them on up to
:data:`MAX_WORKERS` Python threads (NumPy releases the GIL in its loops and in BLAS;
:func:`in_threads`) and sets BLAS to one thread around them (:func:`single_threaded_blas`,
through OpenBLAS's per-thread ``openblas_set_num_threads_local`` found in the process's mapped
libraries). Used by :mod:`planner.bounds`, :mod:`planner.tiles` and :mod:`planner.rbf`.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
from concurrent.futures import ThreadPoolExecutor

#: most threads of the candidate passes and of the ascent (each with single-threaded BLAS)
MAX_WORKERS = 4


@functools.lru_cache(maxsize=1)
def _openblas_local_threads():
    """NumPy's OpenBLAS ``openblas_set_num_threads_local`` (per calling thread, OpenBLAS >=
    0.3.27), or None where it cannot be found."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line and "numpy" in line}
        for path in sorted(paths):
            fn = getattr(ctypes.CDLL(path), "openblas_set_num_threads_local", None)
            if fn is not None:
                fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
                return fn
    except (OSError, IndexError):
        pass
    return None


@contextlib.contextmanager
def single_threaded_blas():
    """Run the block's NumPy BLAS calls on one thread (this thread only).

    The products here are thin (K ~ 13 columns): one thread runs them at full speed, while
    OpenBLAS's worker threads, spinning for work on a machine whose cores are busy, were seen to
    make them 5-20x slower. A no-op where NumPy's OpenBLAS lacks the per-thread setting."""
    fn = _openblas_local_threads()
    if fn is None:
        yield
        return
    previous = fn(1)
    try:
        yield
    finally:
        fn(previous)


def workers() -> int:
    """Threads the planner uses: the CPUs this process may run on, at most :data:`MAX_WORKERS`."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, min(MAX_WORKERS, n))


def in_threads(job, parts: list) -> list:
    """``[job(part) for part in parts]`` on up to :func:`workers` threads with single-threaded
    BLAS (NumPy releases the GIL in its loops and in BLAS).

    The BLAS thread count is set once, by the calling thread, before the workers start, and
    restored after they have all finished: NumPy's OpenBLAS applies the "per-thread" setting to
    the whole process, so workers that each set and restored it changed it while another was
    inside a BLAS call (the only thread-safety hazard found hunting a heap corruption; OpenBLAS
    does not promise that is safe)."""
    if len(parts) <= 1 or workers() == 1:
        return [job(part) for part in parts]
    with single_threaded_blas(), ThreadPoolExecutor(min(workers(), len(parts))) as pool:
        return list(pool.map(job, parts))


def split_range(n: int, parts: int, quantum: int = 1) -> list[tuple[int, int]]:
    """``parts`` contiguous ranges covering [0, n), boundaries on multiples of ``quantum``."""
    cuts = sorted({min(n, int(round(n * i / parts / quantum)) * quantum) for i in range(parts + 1)} | {n})
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
