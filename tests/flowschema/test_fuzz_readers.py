"""Fuzzing the plan / side-car readers (tools/fuzz_readers.py), short version.

What is measured: 250 mutants of a small baked plan (bytes of the .usdc layer and of both EXR
side-cars, USD values authored with pxr, usda text), each read by ``usd_io.info``,
``read_flow``, ``read_plan``, ``Ldi.read_exr``, ``minwarp info`` and, every 25th,
``minwarp replay --backend cpu``, each mutant in a forked child. The fuzzer runs in a fresh
interpreter (its children must not inherit numba threads started by other tests). The
assertions are the reliability rules: no traceback, no crash or hang, no error of more than one
line, and no read that succeeds with data that differs from the original plan's. The 4000-input
version is marked slow; the 10^5 run is ``python -m tools.fuzz_readers --inputs 100000``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def _fuzz(out: Path, inputs: int, seed: int, replay_every: int, timeout: float = 600.0) -> dict:
    cmd = [sys.executable, "-m", "tools.fuzz_readers", "--inputs", str(inputs), "--seed", str(seed),
           "--out", str(out), "--replay-every", str(replay_every), "--timeout", "60"]
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode in (0, 1), f"fuzzer failed (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr[-3000:]}"
    summary = json.loads((out / "summary.json").read_text())
    summary["table"] = proc.stdout
    return summary


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> dict:
    return _fuzz(tmp_path_factory.mktemp("fuzz"), inputs=250, seed=19, replay_every=25)


def _groups(summary: dict, *classes: str) -> str:
    """The bad groups of ``classes`` as lines (count, cause, how to rebuild the first mutant)."""
    lines = []
    for sig, g in summary["groups"].items():
        if g["class"] in classes:
            f = g["first"]
            lines.append(f"{g['count']:>4}  {sig[:200]}\n      --seed {f['seed']} --only {f['index']}: "
                         f"{json.dumps(f['mutation'])[:200]}")
    return "\n".join(lines)


def test_every_input_was_built_and_classified(short_run):
    s = short_run
    assert s["harness_errors"] == 0, s.get("harness_error_examples")
    assert sum(s["classes"].values()) == s["inputs"] == 250
    assert {k for k in s["by_kind"]} == {"bytes:usdc", "bytes:ldi", "bytes:flow", "value", "text"}
    assert s["by_probe"]["read_plan"] and sum(s["by_probe"]["cli_replay"].values()) == 10
    assert s["classes"]["clean_error"] > 0  # the readers do refuse broken files


def test_no_tracebacks(short_run):
    assert short_run["classes"]["traceback"] == 0, "\n" + _groups(short_run, "traceback")


def test_no_crashes_or_hangs(short_run):
    n = short_run["classes"]["crash"] + short_run["classes"]["timeout"]
    assert n == 0, "\n" + _groups(short_run, "crash", "timeout")


def test_no_wrong_successes(short_run):
    assert short_run["classes"]["wrong_success"] == 0, "\n" + _groups(short_run, "wrong_success")


def test_no_silent_changes(short_run):
    """A corrupted byte read as different but plausible data: only a checksum / content id catches it."""
    assert short_run["classes"]["silent_change"] == 0, "\n" + _groups(short_run, "silent_change")


def test_errors_are_one_line(short_run):
    assert short_run["classes"]["noisy_error"] == 0, "\n" + _groups(short_run, "noisy_error")


def test_mutants_are_deterministic_per_seed():
    """The same (seed, index) gives the same mutation; another index another one."""
    from tools.fuzz_readers import mutate_bytes, mutate_text

    data = bytes(range(256)) * 40
    text = 'def "X" {\n    double a = 1.5\n    string b = "c"\n    int[] d = [1, 2, 3]\n}\n'
    for index in range(20):
        a = mutate_bytes(np.random.default_rng([7, index]), data, "exr")
        b = mutate_bytes(np.random.default_rng([7, index]), data, "exr")
        assert a == b and a[0] != data
        assert mutate_text(np.random.default_rng([7, index]), text) == mutate_text(np.random.default_rng([7, index]), text)
    outs = {mutate_bytes(np.random.default_rng([7, i]), data, "exr")[0] for i in range(20)}
    assert len(outs) >= 15  # two zeroed headers of the same length may coincide


def test_oracle_flags_impossible_plans():
    """The wrong-success oracle: a valid hand-made plan passes, each broken copy is named."""
    import dataclasses

    from flowschema.domain import SampleDomain
    from flowschema.plan import OutputSpec, Plan
    from tools.fuzz_readers import _plan_problems, first_difference

    dom = SampleDomain(("time",), (-1.0,), (1.0,))
    plan = Plan(domain=dom, p=1.0, b=np.array([2.0]), samples=np.array([[0.0], [0.5], [-0.5]]),
                parent=np.array([-1, 0, 0], np.int32), stack_pops=np.array([0, 0, 0], np.int32),
                stack_pushes=np.array([1, 0, 0], np.uint8), tile_size=8, tile_clusters=np.zeros((1, 1), np.int32),
                cluster_bounds=np.ones((1, 1)), cluster_updates=np.ones((3, 1), np.uint8),
                aggregation=(np.array([0, 1, 2, 3]), np.zeros(3, np.int64), np.full(3, 1 / 3)),
                outputs=(OutputSpec("beauty", "single"),))
    assert _plan_problems(plan) == []
    broken = {
        "samples": dataclasses.replace(plan, samples=np.array([[0.0], [np.nan], [-0.5]])),
        "parent": dataclasses.replace(plan, parent=np.array([-1, 2, 0], np.int32)),
        "stack": dataclasses.replace(plan, stack_pops=np.array([0, 0, 2], np.int32)),
        "tile_clusters": dataclasses.replace(plan, tile_clusters=np.full((1, 1), 3, np.int32)),
        "aggregation": dataclasses.replace(plan, aggregation=(np.array([0, 1, 2, 3]), np.array([0, 0, 5]),
                                                             np.full(3, 1 / 3))),
        "p": dataclasses.replace(plan, p=float("inf")),
    }
    for what, bad in broken.items():
        assert _plan_problems(bad), what
        assert first_difference(bad, plan) is not None, what
    assert first_difference(dataclasses.replace(plan, samples=plan.samples.copy()), plan) is None


@pytest.mark.slow
def test_fuzz_readers_long(tmp_path):
    """4000 inputs (about 8 minutes on 2 idle cores)."""
    s = _fuzz(tmp_path, inputs=4_000, seed=20, replay_every=20, timeout=3 * 3600)
    bad = {c: s["classes"][c] for c in ("crash", "timeout", "traceback", "wrong_success", "noisy_error",
                                        "silent_change")}
    assert not any(bad.values()), f"{bad}\n" + _groups(s, *bad)
