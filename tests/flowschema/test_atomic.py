"""flowschema.atomic: a writer's word is not trusted; all or nothing; nothing left behind."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from flowschema import atomic
from usd_plugin.errors import MinwarpError


def _listing(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in sorted(os.listdir(folder))}


@pytest.mark.parametrize("writer, reason", [
    (lambda tmp: None, "wrote no file"),                        # USD / OIIO returning True, no file
    (lambda tmp: tmp.write_bytes(b""), "left an empty file"),  # a full disk's 0-byte result
    (lambda tmp: (_ for _ in ()).throw(OSError(28, "No space left on device")), "No space left on device"),
    (lambda tmp: (_ for _ in ()).throw(MinwarpError(f"{tmp}: OpenImageIO failed (disk)")), "OpenImageIO failed"),
])
def test_a_failed_writer_keeps_the_old_file_and_leaves_no_temporary(tmp_path, writer, reason):
    (tmp_path / "a.exr").write_bytes(b"old a")
    with pytest.raises(MinwarpError) as err:
        atomic.commit([(tmp_path / "b.exr", lambda tmp: tmp.write_bytes(b"new b")), (tmp_path / "a.exr", writer)])
    message = str(err.value)
    assert reason in message and "\n" not in message
    assert message.startswith(f"{tmp_path / 'a.exr'}: cannot write") and "previous file is kept" in message
    assert ".tmp-" not in message  # the user's file name, never the temporary's
    assert _listing(tmp_path) == {"a.exr": b"old a"}  # b.exr was not placed either: all or nothing


def test_commit_places_every_file_with_the_umask_mode(tmp_path):
    old = os.umask(0o077)
    try:
        placed = atomic.commit([(tmp_path / "x" / "a.txt", lambda t: t.write_text("A")),
                                (tmp_path / "x" / "b.txt", lambda t: t.write_text("B"))])
    finally:
        os.umask(old)
    assert placed == [tmp_path / "x" / "a.txt", tmp_path / "x" / "b.txt"]
    assert _listing(tmp_path / "x") == {"a.txt": b"A", "b.txt": b"B"}
    assert {(tmp_path / "x" / n).stat().st_mode & 0o777 for n in ("a.txt", "b.txt")} == {0o600}


def test_temporaries_keep_the_real_suffix_and_name_their_writer(tmp_path):
    tmp = atomic.temp_name(tmp_path / "shot.0001.exr", "0123abcd")
    assert tmp.parent == tmp_path and tmp.name.startswith(".shot.0001.exr.tmp-") and tmp.suffix == ".exr"
    assert f"-{os.getpid()}@" in tmp.name
    assert atomic.remove_stale(tmp_path / "shot.0001.exr") == []  # none yet
    tmp.write_bytes(b"x")
    assert atomic.remove_stale(tmp_path / "shot.0001.exr") == []  # this process is alive
    assert tmp.exists()


def test_a_stale_temporary_folder_is_removed(tmp_path):
    folder = atomic.temp_folder(tmp_path / "p.usdz")
    (folder / "inner.usdc").write_bytes(b"x")
    dead = folder.with_name(folder.name.replace(f"-{os.getpid()}@", "-999999999@"))
    folder.rename(dead)
    assert atomic.remove_stale(tmp_path / "p.usdz") == [dead]
    assert os.listdir(tmp_path) == []


def test_a_folder_in_the_way_is_one_line(tmp_path):
    (tmp_path / "o.exr").mkdir()
    with pytest.raises(MinwarpError, match="o.exr: is a folder"):
        atomic.write_atomically(tmp_path / "o.exr", lambda t: t.write_bytes(b"x"))
