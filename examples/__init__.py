"""The example shots of minwarp, one module per scene of the paper's Table 1.

``SHOTS`` maps a shot name to its module; each module has ``author(path) -> pathlib.Path``,
``EFFECTS`` (comma-separated: ``mb`` motion blur, ``dof`` depth of field, ``shadows`` soft
shadows from an area light, ``caustics`` spectral caustics through glass) and ``FRAME`` (the frame to render). ``python -m examples.build OUTDIR``
writes them all; ``python -m examples.measure`` prints their blur sizes.

``SHOTS`` is built on first use, so that ``python -m examples.<shot>`` does not import the
module it is about to run.
"""
import usd_plugin  # noqa: F401  (registers the minwarp USD schema before any stage is authored)


import importlib

NAMES = ("dancing_dummies", "garden", "bouncing_cubes", "vehicle", "space_station", "prism")
#: the shots ``make demo`` runs by default (the Prism's photon tracing is asked for by name)
DEMO_NAMES = ("dancing_dummies", "garden", "bouncing_cubes", "vehicle", "space_station")


def __getattr__(name):
    if name == "SHOTS":
        shots = {shot: importlib.import_module(f"examples.{shot}") for shot in NAMES}
        globals()["SHOTS"] = shots
        return shots
    raise AttributeError(f"module 'examples' has no attribute {name!r}")
