"""minwarp's runtime: plan executors (paper §5.3, §5.4).

:mod:`gpu.executor` holds the :class:`~gpu.executor.Executor` protocol and the helpers every
executor shares; :mod:`gpu.cpu` is the CPU executor (numba). Import the executors from their
modules (``from gpu.cpu import CpuExecutor``): this package imports nothing heavy itself.
"""
