"""The usdview plugin container (issue 15 item 3), against a stand-in of the usdview API it uses
(usdview is not in the usd-core wheel)."""

from __future__ import annotations

import json

from pxr import Gf, Usd, UsdGeom

from tools.view import usdview_plugin as plug


class Api:
    """The attributes of ``usdviewApi`` the command reads."""

    def __init__(self, stage, camera=None, frame=Usd.TimeCode.Default()):
        self.stage, self.cameraPrim, self.frame = stage, camera, frame


class Registry:
    def __init__(self):
        self.commands = {}

    def registerCommandPlugin(self, name, display, callback):  # noqa: N802
        self.commands[name] = (display, callback)
        return name


class Menu:
    def __init__(self):
        self.items = []

    def addItem(self, item):  # noqa: N802
        self.items.append(item)


class Builder:
    def __init__(self):
        self.menus = {}

    def findOrCreateMenu(self, name):  # noqa: N802
        return self.menus.setdefault(name, Menu())


def _stage(path):
    stage = Usd.Stage.CreateNew(str(path))
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    UsdGeom.Sphere.Define(stage, "/World/Ball")
    stage.GetRootLayer().Save()
    return stage


def test_the_menu_command_opens_the_viewer_on_stage_camera_and_frame(tmp_path):
    stage = _stage(tmp_path / "shot.usda")
    container = plug.MinwarpPluginContainer()
    registry, builder = Registry(), Builder()
    container.registerPlugins(registry, None)
    container.configureView(registry, builder)
    assert builder.menus["minwarp"].items == [plug.COMMAND_NAME]
    display, callback = registry.commands[plug.COMMAND_NAME]
    launched = []
    api = Api(stage, stage.GetPrimAtPath("/World/Cam"), Usd.TimeCode(12.0))
    plug.open_viewer(api, launch=launched.append)
    argv = launched[0]
    assert argv[1:5] == ["-m", "tools.cli", "view", str(tmp_path / "shot.usda")]
    assert argv[argv.index("--camera") + 1] == "/World/Cam" and argv[argv.index("--frame") + 1] == "12"
    assert callback is plug.open_viewer and "minwarp" in display


def test_unsaved_edits_are_viewed_from_a_flattened_copy(tmp_path):
    stage = _stage(tmp_path / "shot.usda")
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        UsdGeom.Sphere(stage.GetPrimAtPath("/World/Ball")).CreateRadiusAttr(7.0)
    argv = plug.viewer_command(Api(stage), workdir=tmp_path)
    copy = argv[4]
    assert copy != str(tmp_path / "shot.usda") and copy.endswith(".flattened.usdc")
    flat = Usd.Stage.Open(copy)
    assert UsdGeom.Sphere(flat.GetPrimAtPath("/World/Ball")).GetRadiusAttr().Get() == 7.0
    assert "--camera" not in argv and "--frame" not in argv


def test_plug_info_names_the_container():
    info = json.loads((plug.plugin_folder() / "plugInfo.json").read_text())
    plugin = info["Plugins"][0]
    assert plugin["Type"] == "python" and plugin["Name"] == plug.__name__
    (type_name, spec), = plugin["Info"]["Types"].items()
    assert type_name == f"{plug.__name__}.{plug.MinwarpPluginContainer.__name__}"
    assert spec["bases"] == ["pxr.Usdviewq.plugin.PluginContainer"]
