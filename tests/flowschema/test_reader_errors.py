"""Plan and side-car readers: a mismatched, mistyped, non-finite or truncated input is one clear
line (``replay`` and ``info`` exit 2), never a traceback, raw library output or a wrong image."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import examples
from flowschema import exr_io, usd_io
from tools.cli import main
from usd_plugin.errors import MinwarpError


@pytest.fixture(scope="module")
def plans(tmp_path_factory) -> tuple[Path, Path]:
    """Two plans of the same shot that differ only in the pilot count (so in their flow side-cars)."""
    root = tmp_path_factory.mktemp("readers")
    scene = examples.SHOTS["dancing_dummies"].author(root / "dd" / "dancing_dummies.usda")
    a, b = root / "a" / "a.usdc", root / "b" / "b.usdc"
    shot = [str(scene), "--res", "16x16", "--shading", "albedo"]
    assert main(["bake", *shot, "--pilots", "8", "-o", str(a)]) == 0
    assert main(["bake", *shot, "--pilots", "6", "-o", str(b)]) == 0
    return a, b


def _copy(plan: Path, to: Path) -> Path:
    to.mkdir(parents=True, exist_ok=True)
    for f in plan.parent.glob(plan.stem + ".*"):
        shutil.copy(f, to / f.name)
    return to / plan.name


def _one_line_error(capsys, argv, *fragments) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("minwarp: "), captured.err
    assert "Traceback" not in captured.err and "Warning" not in captured.out + captured.err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def _author(plan: Path, name: str, value, type_name=None, prim="/MinwarpPlan") -> None:
    """Re-author ``prim.name`` in the layer file (with another type when ``type_name`` is given)."""
    from pxr import Sdf, Usd

    stage = Usd.Stage.Open(str(plan))
    p = stage.GetPrimAtPath(prim)
    if type_name is not None:
        p.RemoveProperty(name)
        p.CreateAttribute(name, getattr(Sdf.ValueTypeNames, type_name)).Set(value)
    else:
        p.GetAttribute(name).Set(value)
    stage.GetRootLayer().Save()


def test_side_cars_swapped_between_two_plans_of_the_same_shot_are_refused(plans, tmp_path, capsys):
    a, b = plans
    for side in ("ldi", "flow"):
        mixed = _copy(a, tmp_path / side)
        shutil.copy(b.with_name(f"b.{side}.exr"), mixed.with_name(f"a.{side}.exr"))
        out = tmp_path / side / "o.exr"
        _one_line_error(capsys, ["replay", str(mixed), "--backend", "cpu", "-o", str(out)],
                        f"a.{side}.exr belongs to another plan")
        assert not out.exists()
    # the untouched pair still replays
    assert main(["replay", str(a), "--backend", "cpu", "-o", str(tmp_path / "ok.exr")]) == 0


@pytest.mark.parametrize("name, value", [
    ("minwarp:plan:aggregation:values", "nan"),
    ("minwarp:plan:samples", "nan"),
    ("minwarp:plan:clusterBounds", "inf"),
])
def test_non_finite_plan_values_are_refused(plans, tmp_path, capsys, name, value):
    from pxr import Usd, Vt

    plan = _copy(plans[0], tmp_path)
    stage = Usd.Stage.Open(str(plan))
    values = np.array(stage.GetPrimAtPath("/MinwarpPlan").GetAttribute(name).Get(), np.float64)
    del stage
    values[len(values) // 2] = float(value)
    _author(plan, name, Vt.DoubleArray.FromNumpy(values))
    _one_line_error(capsys, ["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
                    name, "non-finite")
    assert not (tmp_path / "o.exr").exists()


def _retyped(plan: Path, declaration: str, replacement: str) -> Path:
    """The plan as a .usda beside it with the line declaring ``declaration`` replaced (USD keeps
    the schema's type when asked to create a differently typed attribute: only text can)."""
    from pxr import Sdf

    lines = Sdf.Layer.FindOrOpen(str(plan)).ExportToString().splitlines()
    hits = [i for i, line in enumerate(lines) if line.strip().startswith(declaration)]
    assert len(hits) == 1, declaration
    lines[hits[0]] = replacement
    out = plan.with_suffix(".usda")
    out.write_text("\n".join(lines) + "\n")
    return out


def test_a_plan_attribute_of_the_wrong_type_is_one_line_in_replay_and_info(plans, tmp_path, capsys):
    plan = _copy(plans[0], tmp_path)
    retyped = _retyped(plan, "uniform int minwarp:plan:sampleCount =", "uniform double minwarp:plan:sampleCount = 3.5")
    _one_line_error(capsys, ["info", str(retyped)], "minwarp:plan:sampleCount is a double, the schema says int")
    _one_line_error(capsys, ["replay", str(retyped), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
                    "minwarp:plan:sampleCount is a double")
    retyped = _retyped(plan, "uniform double minwarp:flow:kernelScale =", 'uniform string minwarp:flow:kernelScale = "big"')
    _one_line_error(capsys, ["info", "--json", str(retyped)], "minwarp:flow:kernelScale is a string")


def test_a_truncated_side_car_is_one_line_without_raw_openexr_output(plans, tmp_path, capsys):
    for side in ("ldi", "flow"):
        plan = _copy(plans[0], tmp_path / side)
        exr = plan.with_name(f"a.{side}.exr")
        exr.write_bytes(exr.read_bytes()[: exr.stat().st_size * 2 // 3])
        _one_line_error(capsys, ["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
                        f"a.{side}.exr: not a readable OpenEXR file")


def test_non_finite_side_car_values_are_refused(plans, tmp_path):
    plan = _copy(plans[0], tmp_path)
    ldi, flow, _ = usd_io.read_flow(plan)
    parts, meta = exr_io.read_parts(plan.with_name("a.ldi.exr"))
    k, y, x = np.argwhere(ldi.coverage)[0]
    parts[k][1]["Z"][y, x] = np.nan
    exr_io.write_parts(plan.with_name("a.ldi.exr"), parts, meta)
    with pytest.raises(MinwarpError, match=rf"layer{k} depth Z is nan at pixel \({x}, {y}\)"):
        usd_io.read_flow(plan)
    # an empty texel's infinite depth is the format's own meaning: accepted
    assert np.isinf(ldi.depth[~ldi.coverage]).all() and (~ldi.coverage).any()

    plan = _copy(plans[0], tmp_path / "flow")
    parts, meta = exr_io.read_parts(plan.with_name("a.flow.exr"))
    valid = parts[0][1]["valid"] != 0
    parts[0][1]["root.X"][np.argwhere(valid)[0][0], np.argwhere(valid)[0][1]] = np.inf
    exr_io.write_parts(plan.with_name("a.flow.exr"), parts, meta)
    with pytest.raises(MinwarpError, match=r"a.flow.exr: flow root .* 1 non-finite values"):
        usd_io.read_flow(plan)


def test_truncated_layer_and_folder_messages_say_what_is_wrong(plans, tmp_path, capsys):
    plan = _copy(plans[0], tmp_path)
    plan.write_bytes(plan.read_bytes()[:3000])
    line = _one_line_error(capsys, ["info", str(plan)], "not a readable USD layer", "possibly truncated")
    assert "pxrInternal" not in line and "stage.cpp" not in line
    _one_line_error(capsys, ["info", str(tmp_path)], "is a folder")


def test_the_half_precision_hint_names_the_flag(tmp_path):
    from tests.flowschema.test_usd_io import make_flow, make_ldi

    flow = make_flow()
    flow.weights[...] = 1e6
    (tmp_path / "shot.usda").write_text("#usda 1.0\n")
    with pytest.raises(MinwarpError, match="--precision float"):
        usd_io.write_flow(tmp_path / "f.usdc", make_ldi(), flow, tmp_path / "shot.usda")


def test_a_changed_value_that_passes_every_range_check_is_caught_by_the_digest(plans, tmp_path, capsys):
    """A flipped bit in a stored weight reads as another valid number: only the digest sees it."""
    from pxr import Sdf, Vt

    plan = _copy(plans[0], tmp_path)
    layer = Sdf.Layer.FindOrOpen(str(plan))
    attr = layer.GetAttributeAtPath("/MinwarpPlan.minwarp:plan:aggregation:values")
    values = np.array(attr.default, np.float64)
    values[0] = np.nextafter(values[0], np.inf)  # the next float64: one bit
    attr.default = Vt.DoubleArray.FromNumpy(values)
    layer.Save()
    _one_line_error(capsys, ["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
                    "do not match its digest")
    _one_line_error(capsys, ["info", str(plan)], "do not match its digest")
    # a tool that edits on purpose drops the digest: the edit is then read as it is
    from pxr import Usd

    stage = Usd.Stage.Open(str(plan))
    stage.GetPrimAtPath("/MinwarpPlan").ClearCustomDataByKey(usd_io.DIGEST)
    stage.GetRootLayer().Save()
    del stage
    assert main(["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")]) == 0


DATA = Path(__file__).resolve().parents[1] / "data"


def test_a_layer_that_crashes_usd_core_is_one_line(tmp_path, capsys):
    """tests/data/usd_core_segfault.usdc (a fuzz mutant: 24 bytes of a plan .usdc set to 0xFF) kills
    the process with SIGSEGV inside ``UsdStage::Open`` in usd-core 26.11; the commands read layers
    in a probe child first, so it is one line (a usd-core that no longer crashes gives its own)."""
    bad = tmp_path / "plan.usdc"
    shutil.copy(DATA / "usd_core_segfault.usdc", bad)
    for argv in (["info", str(bad)], ["replay", str(bad), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
                 ["plan", str(bad), "-o", str(tmp_path / "q.usdc")]):
        _one_line_error(capsys, argv, str(bad))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.usdc"]


def test_the_probe_turns_a_crash_a_hang_and_a_memory_blow_up_into_one_line(plans, monkeypatch):
    import os
    import signal
    import time

    monkeypatch.setattr(usd_io, "_thread_count", lambda: usd_io._THREADS_AT_IMPORT)  # the forked probe
    monkeypatch.setattr(usd_io, "info", lambda path: os.kill(os.getpid(), signal.SIGSEGV))
    with pytest.raises(MinwarpError, match=r"usd-core crashed reading this layer \(SIGSEGV\)"):
        usd_io.probe_layer(plans[0])
    monkeypatch.setattr(usd_io, "info", lambda path: bytearray(usd_io.PROBE_MEMORY + (1 << 30)))
    with pytest.raises(MinwarpError, match="needs more than 4 GiB"):
        usd_io.probe_layer(plans[0])
    monkeypatch.setattr(usd_io, "PROBE_SECONDS", 0.5)
    monkeypatch.setattr(usd_io, "info", lambda path: time.sleep(30))
    with pytest.raises(MinwarpError, match="did not finish reading this layer in 0 s"):
        usd_io.probe_layer(plans[0])
    monkeypatch.undo()
    usd_io.probe_layer(plans[0])  # a good layer passes


def test_a_process_with_threads_probes_in_a_fresh_interpreter(plans, tmp_path, monkeypatch):
    """After other threads started (USD's, OpenImageIO's) a forked child can wait forever on a pool
    whose threads it lacks: the probe then spawns an interpreter, which reports the same lines."""
    bad = tmp_path / "plan.usdc"
    shutil.copy(DATA / "usd_core_segfault.usdc", bad)
    monkeypatch.setattr(usd_io, "_thread_count", lambda: usd_io._THREADS_AT_IMPORT + 8)
    monkeypatch.setattr(usd_io, "_probe_forked", lambda path: pytest.fail("forked with threads running"))
    with pytest.raises(MinwarpError, match=r"usd-core crashed reading this layer \(SIGSEGV\)"):
        usd_io.probe_layer(bad)
    usd_io.probe_layer(plans[0])  # a good layer passes


def test_the_probe_works_under_a_tighter_address_space_limit(tmp_path):
    """A farm (or the fuzzer) may already cap the address space below what the probe would ask
    for: the probe stays within that cap and still catches the crash (it used to fail to set its
    own limit, wave the layer through, and let the caller crash)."""
    import subprocess
    import sys

    bad = tmp_path / "plan.usdc"
    shutil.copy(DATA / "usd_core_segfault.usdc", bad)
    script = (
        "import os, resource, sys\n"
        "from tools.cli import main\n"
        "import flowschema.usd_io, flowschema.ldi, pxr.Usd, tools.bake  # loaded before the cap\n"
        "vm = int(open('/proc/self/statm').read().split()[0]) * os.sysconf('SC_PAGE_SIZE')\n"
        "resource.setrlimit(resource.RLIMIT_AS, (vm + (2 << 30), vm + (2 << 30)))\n"
        f"sys.exit(main(['info', {str(bad)!r}]))\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "crashed" in r.stderr


def test_a_plausible_changed_pixel_is_caught_by_the_recomputed_content_id(plans, tmp_path, capsys):
    """A flipped bit in an uncompressed EXR chunk (no checksum) that leaves a plausible value: the
    content id is recomputed from the pixels read, so it is one line, not a different image."""
    plan = _copy(plans[0], tmp_path)
    side = plan.with_name("a.flow.exr")
    parts, meta = exr_io.read_parts(side)
    channels = parts[0][1]
    y, x = np.argwhere(channels["valid"] != 0)[0]
    channels["root.X"][y, x] += 0.25  # still finite, still inside the frame
    exr_io.write_parts(side, parts, meta)  # the header (and its own digest) stay valid
    _one_line_error(capsys, ["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
                    "do not match the layer's content id")
