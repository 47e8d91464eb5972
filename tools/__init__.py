"""The minwarp command line, the ground-truth ray tracer, demos and benchmarks."""

import usd_plugin  # noqa: F401  (registers the minwarp USD schema before any stage is opened)
