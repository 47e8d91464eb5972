"""Registering the minwarp USD plugin: the codeless schema in ``usd_plugin/resources``.

USD learns about plugins in two ways:

- ``PXR_PLUGINPATH_NAME`` set *before* ``pxr`` is imported (DCCs, usdview; ``python -m
  usd_plugin`` prints the value);
- ``Plug.Registry().RegisterPlugins(path)`` after import, which :func:`register` does. It only
  takes effect if USD's schema registry has not been used yet (no stage opened, no schema looked
  up): afterwards the type ``MinwarpPlan_1`` exists but has no prim definition, ``IsA`` fails and
  fallbacks vanish. :func:`register` checks for that and raises :class:`MinwarpError` instead of
  letting files silently lose their schema.

``import flowschema`` calls :func:`register`, so import flowschema before opening stages.
This module also names the schema's identifiers and the file-format version, so that
``flowschema.usd_io`` and :mod:`usd_plugin.validators` agree on them.
"""

from __future__ import annotations

from pathlib import Path

from usd_plugin.errors import MinwarpError

RESOURCES = Path(__file__).resolve().parent / "resources"
"""Directory of the generated ``plugInfo.json`` + ``generatedSchema.usda``."""

PLAN_TYPE = "MinwarpPlan_1"
FLOW_TYPE = "MinwarpFlowModel_1"
LDI_LAYER_API = "MinwarpLdiLayerAPI_1"
DIELECTRIC_API = "MinwarpDielectricAPI_1"  # on a UsdShade Material: minwarp:abbeNumber (caustics)
LDI_LAYER_PREFIX = "minwarp:ldiLayer"
SCHEMA_VERSION = 1
"""Newest ``minwarp:schemaVersion`` this code reads and the one it writes."""

_registered = False


def plugin_path() -> Path:
    """Absolute directory to put in ``PXR_PLUGINPATH_NAME`` (the one holding plugInfo.json)."""
    return RESOURCES


def schema_is_loaded() -> bool:
    """True when USD's schema registry knows the minwarp prim and API definitions."""
    from pxr import Usd

    reg = Usd.SchemaRegistry()
    return (
        reg.FindConcretePrimDefinition(PLAN_TYPE) is not None
        and reg.FindConcretePrimDefinition(FLOW_TYPE) is not None
        and reg.FindAppliedAPIPrimDefinition(LDI_LAYER_API) is not None
    )


def register() -> None:
    """Register the minwarp plugin with USD; idempotent.

    Raises :class:`MinwarpError` when USD's schema registry was used before registration (then
    the schema cannot be loaded any more in this process) or the plugin files are missing.
    """
    global _registered
    if _registered:
        return
    if not (RESOURCES / "plugInfo.json").is_file():
        raise MinwarpError(f"{RESOURCES / 'plugInfo.json'}: minwarp USD plugin file missing; reinstall minwarp")
    from pxr import Plug

    Plug.Registry().RegisterPlugins(str(RESOURCES))  # [] when already registered (env var / earlier call)
    if not schema_is_loaded():
        raise MinwarpError(
            f"the minwarp USD schema ({PLAN_TYPE}) could not be loaded because USD's schema registry "
            "was already in use: import flowschema (or call usd_plugin.register.register()) before "
            "opening any USD stage, or set PXR_PLUGINPATH_NAME="
            f"{RESOURCES} before starting Python"
        )
    _registered = True
