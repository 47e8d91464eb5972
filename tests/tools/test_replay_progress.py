"""Progress of ``minwarp replay`` costs the replay nothing: it counts steps (``on_step``) instead
of asking the executor for full-frame states, which made every step request the whole flow."""

from __future__ import annotations

from pathlib import Path

import examples
from planner.progress import observed
from tools.bake import replay
from tools.cli import main


def test_replay_progress_keeps_the_request_to_the_active_tiles(tmp_path):
    scene = examples.SHOTS["bouncing_cubes"].author(tmp_path / "bc.usda")  # motion blur, static floor
    plan = tmp_path / "p.usdc"
    assert main(["bake", str(scene), "--res", "48x48", "--shading", "albedo", "-q", "-o", str(plan)]) == 0
    seen = []
    with observed(lambda stage, done, total: seen.append((stage, done, total))):
        _, stats, files = replay(plan, tmp_path / "r.exr", backend="cpu", log=lambda m: None)
    steps = [d for s, d, _ in seen if s == "replay"]
    assert steps == list(range(1, stats["steps"] + 1))  # every step reported, in order
    assert stats["requested_fraction"] < 0.9, stats  # was 1.0: the progress callback forced full requests
    assert Path(files[0]).is_file()
