"""The minwarp command line, the ground-truth ray tracer, demos and benchmarks.

This package imports nothing itself, so that ``minwarp --help`` starts without USD, numba or GL.
Every module that opens a USD stage imports :mod:`usd_plugin` (directly or through
:mod:`flowschema` / :mod:`tools.shot`), which registers the minwarp schema before the first stage.
"""
