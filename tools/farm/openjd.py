"""Open Job Description job templates for a shot's frame range (jobtemplate-2023-09).

``minwarp farm template SCENE --frames RANGE -o job.yaml [bake and replay flags]`` writes a job
of two steps over the range, which ``openjd run`` runs locally and AWS Deadline Cloud on a farm:

``Bake``    per frame (or per chunk of ``--chunk N`` contiguous frames, the TASK_CHUNKING
            extension): ``minwarp bake SCENE --frames {{Task.Param.Frame}} ... -o
            OUT/plans/NAME.####.usdc`` — embree and the flow fit, CPU work;
``Replay``  depends on Bake; per frame or chunk: ``minwarp replay OUT/plans/NAME.####.usdc
            --frames ... -o OUT/NAME.####.exr`` — the warp, where a GPU pays (a farm can send it
            to GPU hosts with host requirements).

With ``--parts N`` (N >= 2), one heavy frame is spread over N tasks (:mod:`tools.farm.parts`):

``Replay``  per (frame, part): ``minwarp replay ... --part {{Task.Param.Part}}/N -o
            OUT/parts/NAME.####.part<P>.exr`` — the partial sums of one part of the frame;
``Merge``   depends on Replay; per frame or chunk: ``minwarp merge OUT/parts/NAME.####.part1.exr
            ... partN.exr --frames ... -o OUT/NAME.####.exr`` — the frame's images, equal to a
            plain replay with ``--tolerance 0`` within 1e-5 (parts replay the fixed plan).

Every step runs with ``--progress openjd --skip-existing``: the tasks report ``openjd_progress`` /
``openjd_status`` lines, a re-queued task finishes what a killed one left, and a task whose frame
fails exits non-zero (2 or 3), which fails the task and the job. A cancel sends SIGTERM: the
command exits 143 and leaves nothing half-written (:mod:`tools.cli`).

Job parameters: ``SceneFile`` (PATH, in), ``OutputDir`` (PATH, out), ``Frames`` (STRING, an
OpenJD range expression such as ``1001-1100:2,1200``), ``Python`` (the interpreter that has
minwarp installed; default: the one writing the template). ``bundle(...)`` writes the same
template as a Deadline Cloud job bundle: ``template.yaml``, ``parameter_values.yaml`` and
``asset_references.yaml``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from flowschema import atomic

SPEC = "jobtemplate-2023-09"


def range_expression(frames) -> str:
    """Frames as an OpenJD range expression: runs of equal steps ``a-b:s`` (``a-b`` for step 1),
    single frames as numbers, comma separated (``1001-1009:2,1200``)."""
    frames = [int(f) for f in frames]
    items: list[str] = []
    i = 0
    while i < len(frames):
        j = i + 1
        if j < len(frames) and frames[j] > frames[i]:
            step = frames[j] - frames[i]
            while j + 1 < len(frames) and frames[j + 1] - frames[j] == step:
                j += 1
            if j - i >= 2 or step == 1:
                items.append(f"{frames[i]}-{frames[j]}" + (f":{step}" if step != 1 else ""))
                i = j + 1
                continue
        items.append(str(frames[i]))
        i += 1
    return ",".join(items)


def job_template(scene: Path, frames, out_dir: Path, bake_args: list[str], replay_args: list[str],
                 chunk: int = 1, name: str | None = None, python: str | None = None,
                 template_dir: Path = Path("."), parts: int = 1) -> dict:
    """The job template (a dict, ready for YAML); see the module doc. PATH defaults are relative
    to ``template_dir``, the folder the template is written to (OpenJD joins them to it).
    ``parts`` >= 2: each frame replayed as that many parts, then merged."""
    name = name or Path(scene).stem.split(".")[0]
    task_param: dict = {"name": "Frame", "type": "INT", "range": "{{Param.Frames}}"}
    extensions: list[str] = []
    if chunk > 1:
        task_param = {"name": "Frame", "type": "CHUNK[INT]", "range": "{{Param.Frames}}",
                      "chunks": {"defaultTaskCount": int(chunk), "rangeConstraint": "CONTIGUOUS"}}
        extensions = ["TASK_CHUNKING"]
    plans = "{{Param.OutputDir}}/plans/" + name + ".####.usdc"
    images = "{{Param.OutputDir}}/" + name + ".####.exr"
    farm = ["--frames", "{{Task.Param.Frame}}", "--progress", "openjd", "--skip-existing"]

    def step(step_name: str, args: list[str], depends: str | None = None, params: list | None = None) -> dict:
        s = {
            "name": step_name,
            "parameterSpace": {"taskParameterDefinitions": params or [dict(task_param)]},
            "script": {"actions": {"onRun": {
                "command": "{{Param.Python}}",
                "args": ["-m", "tools.cli", *args],
                "cancelation": {"mode": "NOTIFY_THEN_TERMINATE", "notifyPeriodInSeconds": 30},
            }}},
        }
        if depends:
            s["dependencies"] = [{"dependsOn": depends}]
        return s

    template = {
        "specificationVersion": SPEC,
        "name": f"minwarp {name} {range_expression(frames)}",
        "parameterDefinitions": [
            _path_param("SceneFile", "FILE", "IN", scene, template_dir, "the USD shot"),
            _path_param("OutputDir", "DIRECTORY", "OUT", out_dir, template_dir, "plans/ and the images"),
            {"name": "Frames", "type": "STRING", "default": range_expression(frames),
             "description": "OpenJD range expression, e.g. 1001-1100:2"},
            {"name": "Python", "type": "STRING", "default": python or sys.executable,
             "description": "Python interpreter with minwarp installed"},
        ],
        "steps": [step("Bake", ["bake", "{{Param.SceneFile}}", *farm, *bake_args, "-o", plans])],
    }
    if parts < 2:
        template["steps"].append(step("Replay", ["replay", plans, *farm, *replay_args, "-o", images], depends="Bake"))
    else:
        part_files = ["{{Param.OutputDir}}/parts/" + name + f".####.part{i}.exr" for i in range(1, parts + 1)]
        template["steps"].append(step(
            "Replay", ["replay", plans, *farm, *replay_args, "--part", "{{Task.Param.Part}}/" + str(parts),
                       "-o", "{{Param.OutputDir}}/parts/" + name + ".####.part{{Task.Param.Part}}.exr"],
            depends="Bake", params=[{"name": "Frame", "type": "INT", "range": "{{Param.Frames}}"},
                                    {"name": "Part", "type": "INT", "range": f"1-{parts}"}]))
        template["steps"].append(step("Merge", ["merge", *part_files, *farm, "-o", images], depends="Replay"))
    if extensions:
        template["extensions"] = extensions
    return template


def _path_param(name: str, kind: str, flow: str, path: Path, folder: Path, description: str) -> dict:
    """A PATH job parameter; its default is ``path`` relative to the template's folder when it
    lies inside it (OpenJD joins defaults to that folder and refuses ones outside it), else none
    (the job is then run with ``-p NAME=PATH``: :func:`missing_parameters`)."""
    import os

    param = {"name": name, "type": "PATH", "objectType": kind, "dataFlow": flow, "description": description}
    rel = Path(os.path.relpath(Path(path).resolve(), Path(folder).resolve()))
    if not rel.parts or rel.parts[0] != "..":
        param["default"] = rel.as_posix()
    return param


def missing_parameters(template: dict, scene: Path, out_dir: Path) -> dict[str, str]:
    """``{name: absolute path}`` of the PATH parameters without a default (pass them as ``-p``)."""
    given = {"SceneFile": scene, "OutputDir": out_dir}
    return {p["name"]: str(Path(given[p["name"]]).resolve()) for p in template["parameterDefinitions"]
            if p["type"] == "PATH" and "default" not in p}


def check(template: dict) -> None:
    """Validate ``template`` with openjd-model when it is installed (a test extra and what
    ``openjd run`` uses); raise ValueError naming the problem."""
    try:
        from openjd.model import decode_job_template
    except ImportError:
        return
    decode_job_template(template=template, supported_extensions=template.get("extensions", []))


def write_template(path: Path, template: dict) -> Path:
    """The template as YAML at ``path`` (atomically)."""
    import yaml

    text = yaml.safe_dump(template, sort_keys=False, width=1000)
    return atomic.write_atomically(path, lambda tmp: Path(tmp).write_text(text))


def write_bundle(folder: Path, template: dict, given: dict[str, str] | None = None) -> list[Path]:
    """A Deadline Cloud job bundle in ``folder`` (the ``template_dir`` of ``template``): the
    template, its parameter values (the defaults, as absolute paths) and the asset references
    (the scene in, the output folder out)."""
    import yaml

    folder = Path(folder)
    params = {p["name"]: (str((folder / p["default"]).resolve()) if p["type"] == "PATH" else p["default"])
              for p in template["parameterDefinitions"] if "default" in p}
    params.update(given or {})
    values = {"parameterValues": [{"name": k, "value": v} for k, v in params.items()]}
    assets = {"assetReferences": {"inputs": {"filenames": [params["SceneFile"]], "directories": []},
                                  "outputs": {"directories": [params["OutputDir"]]}}}
    texts = {
        folder / "template.yaml": yaml.safe_dump(template, sort_keys=False, width=1000),
        folder / "parameter_values.yaml": yaml.safe_dump(values, sort_keys=False),
        folder / "asset_references.yaml": yaml.safe_dump(assets, sort_keys=False),
    }
    folder.mkdir(parents=True, exist_ok=True)
    return atomic.commit([(p, (lambda t: (lambda tmp: Path(tmp).write_text(t)))(text)) for p, text in texts.items()])
