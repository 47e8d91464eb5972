"""Writes that fail (a full disk, a file-size limit, a read-only folder) never report success and
never destroy the previous output; every file honours the umask; litter of killed writers goes."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import examples
from flowschema.atomic import temp_name
from tools.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def plan(tmp_path_factory) -> Path:
    """A small baked plan of an example shot, with a good replay beside it (``good.exr``, ``.png``)."""
    root = tmp_path_factory.mktemp("writes")
    scene = examples.SHOTS["dancing_dummies"].author(root / "dd" / "dancing_dummies.usda")
    plan = root / "p.usdc"
    assert main(["bake", str(scene), "--res", "48x48", "--shading", "albedo", "-o", str(plan)]) == 0
    assert main(["replay", str(plan), "--backend", "cpu", "-o", str(root / "good.exr")]) == 0
    return plan


def _cli(*args, preexec_fn=None, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, preexec_fn=preexec_fn, cwd=cwd or REPO)


def _hidden(folder: Path) -> list[str]:
    return sorted(n for n in os.listdir(folder) if n.startswith("."))


FULL_DISK_DRIVER = textwrap.dedent("""
    import json, os, shutil, subprocess, sys
    plan, good, mnt = sys.argv[1:4]
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", mnt], check=True)
    results = []
    for free_kib in (0, 4, 8, 12):
        for name in os.listdir(mnt):
            os.unlink(os.path.join(mnt, name))
        for ext in (".exr", ".png"):
            shutil.copy(good + ext, os.path.join(mnt, "o" + ext))
        st = os.statvfs(mnt)
        fill = st.f_bavail * st.f_frsize - free_kib * 1024
        with open(os.path.join(mnt, "fill"), "wb") as f:
            f.write(bytes(max(fill, 0)))
        r = subprocess.run([sys.executable, "-m", "tools.cli", "replay", plan, "--backend", "cpu",
                            "-o", os.path.join(mnt, "o.exr")], capture_output=True, text=True)
        files = {n: open(os.path.join(mnt, n), "rb").read().hex() for n in os.listdir(mnt) if n != "fill"}
        results.append({"free_kib": free_kib, "rc": r.returncode, "stdout": r.stdout, "stderr": r.stderr,
                        "files": files})
    print(json.dumps(results))
""")


def test_replay_onto_a_full_disk_fails_and_keeps_the_previous_image(plan, tmp_path):
    """The reported defect: a full disk made ``replay`` print 'wrote' and leave 0-byte files."""
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("mount") is None:
        pytest.skip("needs root, unshare and mount for a private tmpfs")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    good = plan.parent / "good"
    r = subprocess.run(["unshare", "-m", "--", sys.executable, "-c", FULL_DISK_DRIVER, str(plan), str(good), str(mnt)],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    if r.returncode != 0 and "mount" in r.stderr:
        pytest.skip(f"no private tmpfs here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    before = {ext: (plan.parent / f"good{ext}").read_bytes().hex() for ext in (".exr", ".png")}
    failed = 0
    for case in json.loads(r.stdout):
        where = f"{case['free_kib']} KiB free: {case['stderr']}"
        if case["rc"] == 0:  # enough space after all: both files complete, and said so
            assert "wrote" in case["stdout"], where
            continue
        failed += 1
        assert case["rc"] == 2, where
        lines = case["stderr"].strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("minwarp: ") and "o." in lines[0], where
        assert "wrote" not in case["stdout"], where
        assert "previous file is kept" in lines[0], where
        assert case["files"] == {"o.exr": before[".exr"], "o.png": before[".png"]}, where  # untouched, no litter
    assert failed >= 2  # 0 and 4 KiB free cannot hold a 48x48 EXR and its preview


def _limit_file_size(limit: int):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_replay_past_a_file_size_limit_fails_and_keeps_the_previous_image(plan, tmp_path):
    """The same guarantee without root: RLIMIT_FSIZE cuts every write short, as a full disk does."""
    for ext in (".exr", ".png"):
        shutil.copy(plan.parent / f"good{ext}", tmp_path / f"o{ext}")
    before = {n: (tmp_path / n).read_bytes() for n in ("o.exr", "o.png")}
    size = len(before["o.exr"])
    r = _cli("replay", plan, "--backend", "cpu", "-o", tmp_path / "o.exr", preexec_fn=_limit_file_size(size // 2))
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "o.exr: cannot write" in lines[0], r.stderr
    assert "wrote" not in r.stdout
    assert {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)} == before


def test_outputs_and_plans_honour_the_umask(plan, tmp_path):
    old = os.umask(0o027)
    try:
        assert main(["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")]) == 0
        assert main(["plan", str(plan), "-o", str(tmp_path / "q.usdc")]) == 0
    finally:
        os.umask(old)
    modes = {n: stat.S_IMODE((tmp_path / n).stat().st_mode) for n in os.listdir(tmp_path)}
    assert set(modes) >= {"o.exr", "o.png", "q.usdc", "q.ldi.exr", "q.flow.exr"}
    assert set(modes.values()) == {0o640}, modes


def test_stale_temporaries_of_dead_writers_are_removed_and_live_ones_kept(plan, tmp_path):
    """kill -9 during a write leaves hidden temporaries: the next run of the same output removes
    them, but never those of a writer that still runs (a farm task writing the same folder)."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        def litter(final: Path, pid: int) -> Path:
            name = temp_name(final, "0badf00d").name.replace(f".tmp-{os.getpid()}@", f".tmp-{pid}@")
            (tmp_path / name).write_bytes(b"partial")
            return tmp_path / name

        stale = [litter(tmp_path / n, dead.pid) for n in ("q.usdc", "q.ldi.exr", "q.flow.exr", "o.exr", "o.png")]
        kept = litter(tmp_path / "o.exr", live.pid)
        other = tmp_path / ".someone-else.tmp-1@host-0badf00d.exr"
        other.write_bytes(b"not ours")
        assert main(["plan", str(plan), "-o", str(tmp_path / "q.usdc")]) == 0
        assert main(["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")]) == 0
        assert not any(p.exists() for p in stale)
        assert kept.exists() and other.exists()
        assert _hidden(tmp_path) == sorted([kept.name, other.name])
    finally:
        live.kill()
        live.wait()


def test_a_read_only_folder_is_one_line_for_every_writing_command(plan, tmp_path):
    """A read-only file system (or folder, for a non-root user): one line, exit 2, for each verb."""
    ro = tmp_path / "ro"
    ro.mkdir()
    scene = next(plan.parent.glob("dd/*.usda"))
    shot = [scene, "--res", "16x16", "--shading", "albedo"]
    verbs = {
        "render": ["render", *shot, "--backend", "cpu", "-o", ro / "r.exr"],
        "bake": ["bake", *shot, "-o", ro / "b.usdc"],
        "flow": ["flow", *shot, "-o", ro / "f.usdc"],
        "plan": ["plan", plan, "-o", ro / "q.usdc"],
        "replay": ["replay", plan, "--backend", "cpu", "-o", ro / "o.exr"],
        "ldi": ["ldi", *shot, "-o", ro / "l.exr"],
    }
    # a private read-only bind mount when root (permission bits do not bind root), else chmod
    if os.geteuid() == 0 and shutil.which("unshare"):
        mount = f"mount --bind {ro} {ro} && mount -o remount,bind,ro {ro}"
        runs = {v: subprocess.run(["unshare", "-m", "sh", "-c", f"{mount} && exec \"$@\"", "sh", sys.executable,
                                   "-m", "tools.cli", *map(str, a)], capture_output=True, text=True, timeout=300,
                                  cwd=REPO) for v, a in verbs.items()}
    else:
        ro.chmod(0o555)
        runs = {v: _cli(*a) for v, a in verbs.items()}
    for verb, r in runs.items():
        if "mount:" in r.stderr:
            pytest.skip(f"no private read-only mount here: {r.stderr.strip()}")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, (verb, r.stderr)
        assert lines[-1].startswith("minwarp: ") and str(ro) in lines[-1], (verb, r.stderr)
        assert "Traceback" not in r.stderr, (verb, r.stderr)
    assert os.listdir(ro) == []


def test_info_into_a_closed_pipe_is_quiet(plan):
    """``minwarp info plan.usdc | head -1``: no BrokenPipeError traceback when the reader has gone
    (here deterministically: the pipe's read end is closed before ``info`` writes)."""
    for flags in ([], ["--json"]):
        read, write = os.pipe()
        os.close(read)
        try:
            r = subprocess.run([sys.executable, "-m", "tools.cli", "info", *flags, str(plan)], stdout=write,
                               stderr=subprocess.PIPE, text=True, timeout=120, cwd=REPO)
        finally:
            os.close(write)
        assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
        assert r.returncode == 141, r.stderr


def test_upper_case_extension_is_written_and_reported_as_given(plan, tmp_path, capsys):
    assert main(["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "x.EXR")]) == 0
    assert sorted(os.listdir(tmp_path)) == ["x.EXR", "x.png"]
    assert f"wrote {tmp_path / 'x.EXR'}" in capsys.readouterr().out


def test_bake_past_a_file_size_limit_keeps_the_previous_plan(plan, tmp_path):
    """A full disk during the plan write was a RuntimeError traceback; now one line, old plan kept."""
    scene = next(plan.parent.glob("dd/*.usda"))
    target = tmp_path / "p.usdc"
    assert main(["bake", str(scene), "--res", "16x16", "--shading", "albedo", "-o", str(target)]) == 0
    before = {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)}
    limit = min(len(b) for n, b in before.items() if n.endswith(".exr")) // 2
    r = _cli("bake", scene, "--res", "24x24", "--shading", "albedo", "-o", target, preexec_fn=_limit_file_size(limit))
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("minwarp: ") and "Traceback" not in r.stderr, r.stderr
    assert "cannot write" in r.stderr and "previous file is kept" in r.stderr
    assert {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)} == before
