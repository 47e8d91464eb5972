"""A usdview plugin container: a "minwarp" menu that opens ``minwarp view`` on usdview's stage,
camera and frame (issue 15 item 3).

usdview loads plugin containers through USD's plugin system. To install it (usdview ships with
OpenUSD builds, not with the usd-core wheel), make this package importable by usdview's Python
and add the folder that holds this module's ``plugInfo.json`` to ``PXR_PLUGINPATH_NAME``::

    export PXR_PLUGINPATH_NAME=$(python -m tools.view.usdview_plugin)$PXR_PLUGINPATH_NAME
    usdview shot.usda      # menu minwarp > View with minwarp

The command runs ``minwarp view`` in its own process (its pyglet window and usdview's Qt do not
share an event loop): on the stage's file, or, when the stage has unsaved edits (a dirty layer
or a session layer with opinions), on a flattened copy exported to a temporary folder; with
``--camera`` = usdview's current camera (when it shows one) and ``--frame`` = its current frame.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

try:  # usdview is not in the usd-core wheel: the container still imports (tests use a stand-in)
    from pxr.Usdviewq.plugin import PluginContainer
except ImportError:  # pragma: no cover - depends on the USD build
    PluginContainer = object

COMMAND_NAME = "MinwarpPluginContainer.view"


def viewer_command(usdview_api, python: str | None = None, workdir: Path | None = None) -> list[str]:
    """The ``minwarp view`` command line for usdview's current stage, camera and frame."""
    stage = usdview_api.stage
    path = _stage_file(stage, workdir)
    argv = [python or sys.executable, "-m", "tools.cli", "view", str(path)]
    camera = getattr(usdview_api, "cameraPrim", None)
    if camera is not None and camera.IsValid():
        argv += ["--camera", str(camera.GetPath())]
    frame = getattr(usdview_api, "frame", None)
    if frame is not None and not frame.IsDefault():
        argv += ["--frame", f"{frame.GetValue():g}"]
    return argv


def _stage_file(stage, workdir: Path | None) -> Path:
    root, session = stage.GetRootLayer(), stage.GetSessionLayer()
    edited = any(layer.dirty for layer in stage.GetUsedLayers()) or (session is not None and not session.empty)
    if not edited and root.realPath:
        return Path(root.realPath)
    folder = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="minwarp-usdview-"))
    out = folder / (Path(root.realPath or "stage").stem + ".flattened.usdc")
    stage.Export(str(out))  # composed and flattened, unsaved edits included
    return out


def open_viewer(usdview_api, launch=subprocess.Popen):
    """The menu command: start ``minwarp view`` (``launch(argv)``; returns what it returns)."""
    return launch(viewer_command(usdview_api))


class MinwarpPluginContainer(PluginContainer):
    """Registers the "View with minwarp" command and puts it in a "minwarp" menu."""

    def registerPlugins(self, plugRegistry, usdviewApi):  # noqa: N802, N803 (usdview's names)
        self._view = plugRegistry.registerCommandPlugin(COMMAND_NAME, "View with minwarp", open_viewer)

    def configureView(self, plugRegistry, plugUIBuilder):  # noqa: N802, N803
        plugUIBuilder.findOrCreateMenu("minwarp").addItem(self._view)


def _register_tf_type() -> None:
    try:
        from pxr import Tf
    except ImportError:  # pragma: no cover
        return
    if PluginContainer is not object:
        Tf.Type.Define(MinwarpPluginContainer)


_register_tf_type()


def plugin_folder() -> Path:
    """The folder to put in ``PXR_PLUGINPATH_NAME`` (it holds ``plugInfo.json``)."""
    return Path(__file__).resolve().parent / "usdview"


if __name__ == "__main__":
    print(f"{plugin_folder()}{':' if sys.platform != 'win32' else ';'}", end="")
