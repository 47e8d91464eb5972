"""Open Job Description job templates for a shot's frame range (jobtemplate-2023-09).

``minwarp farm template SCENE --frames RANGE -o job.yaml [bake and replay flags]`` writes a job
of two steps over the range, which ``openjd run`` runs locally and AWS Deadline Cloud on a farm:

``Bake``    per frame (or per chunk of ``--chunk N`` contiguous frames, the TASK_CHUNKING
            extension): ``minwarp bake SCENE --frames {{Task.Param.Frame}} ... -o
            OUT/plans/NAME.####.usdc`` — embree and the flow fit, CPU work;
``Replay``  depends on Bake; per frame or chunk: ``minwarp replay OUT/plans/NAME.####.usdc
            --frames ... -o OUT/NAME.####.exr`` — the warp, where a GPU pays (a farm can send it
            to GPU hosts with host requirements).

A heavy frame is spread over N tasks (:mod:`tools.farm.parts`): with ``--parts N`` (N >= 2), or by
default (``--parts auto``) when a low-resolution pre-plan of the range's first frame predicts a CPU
replay above ``--split-above`` seconds (:func:`pre_plan`, :func:`estimate_replay_seconds`, :func:`auto_parts`; the
same N for every frame of the range):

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


#: ``--parts auto``: the predicted single-process CPU replay of a frame above which it is split
#: (seconds, ``--split-above``), and the most parts it is split into
SPLIT_ABOVE_SECONDS = 600.0
MOST_PARTS = 16
#: the pre-plan of ``--parts auto`` is baked at this fraction of the frame's width and height
PRE_PLAN_SCALE = 0.125
PRE_PLAN_MIN_WIDTH = 32


def pre_plan(bake_args: list[str], resolution: tuple[int, int]) -> tuple[list[str], tuple[int, int]]:
    """The bake flags and resolution of the pre-plan of ``--parts auto``: ``bake_args`` without
    ``--res``, and :data:`PRE_PLAN_SCALE` of ``resolution`` (at least :data:`PRE_PLAN_MIN_WIDTH`
    wide, at most the frame)."""
    w, h = resolution
    s = min(1.0, max(PRE_PLAN_SCALE, PRE_PLAN_MIN_WIDTH / max(w, 1)))
    args, rest = [], list(bake_args)
    while rest:
        a = rest.pop(0)
        if a == "--res":
            rest.pop(0) if rest else None
        elif not a.startswith("--res="):
            args.append(a)
    return args, (max(1, round(w * s)), max(1, round(h * s)))


def estimate_replay_seconds(pre_plan_path, resolution: tuple[int, int], max_samples: int | None = None) -> dict:
    """A cheap estimate of one frame's CPU replay (issue 14 item 3) from its pre-plan (the frame
    baked at a low resolution, :func:`pre_plan`): the sample count scaled by ``scale^-n_d`` (the
    Eq. 2 bound of every dimension grows with the image, so does the sample count per dimension;
    capped by ``max_samples``, default the planner's budget) and the searched pixels by
    ``scale^-2``, priced with :func:`tools.bake.predict_replay_seconds`'s cost model.
    ``{"seconds", "samples", "pre_plan_samples", "n_d"}``."""
    from flowschema import usd_io
    from gpu.executor import search_radius
    from planner.plan import DEFAULT_MAX_SAMPLES, replay_work
    from tools import bake as bk

    ldi, flow, plan, _ = usd_io.read_plan(pre_plan_path, ldi_fields="replay")
    lo_w, lo_h = ldi.frame_size
    w, h = resolution
    s = lo_w / float(w)
    n_d = sum(1 for name in plan.domain.names if not name.startswith("view"))
    budget = DEFAULT_MAX_SAMPLES if max_samples is None else int(max_samples)
    samples = min(float(budget), plan.n_samples * (1.0 / s) ** n_d)
    _, searched = replay_work(plan, flow.n_layers, ldi.height, ldi.width)
    searched_hi = searched * (w * h) / float(lo_w * lo_h) * samples / max(plan.n_samples, 1)
    per_searched = bk.CPU_NS_PER_SEARCHED_PIXEL + (2 * search_radius(plan.p) + 1) * bk.CPU_NS_PER_SEARCH_RADIUS
    seconds = 1e-3 * samples * bk.CPU_MS_PER_STEP + 1e-9 * searched_hi * per_searched
    return {"seconds": seconds, "samples": samples, "pre_plan_samples": plan.n_samples, "n_d": n_d}


def auto_parts(predicted_seconds: float, split_above: float = SPLIT_ABOVE_SECONDS) -> int:
    """Parts of a frame predicted to replay in ``predicted_seconds``: 1 up to ``split_above``, else
    ``ceil(predicted / split_above)`` (at most :data:`MOST_PARTS`), so each part stays near it."""
    import math

    if not predicted_seconds > split_above:
        return 1
    return int(min(MOST_PARTS, math.ceil(predicted_seconds / split_above)))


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
