"""Atomic file writes: a reader (or a farm) sees the old file or the whole new one, never a part.

Every file minwarp writes goes through :func:`commit` (several files, all or nothing) or
:func:`write_atomically` (one file):

1. Temporaries of the same targets left by a writer that is gone (killed, crashed) on this host
   are removed first (:func:`remove_stale`); those of a live process, or of another host on a
   shared file system, are never touched.
2. Each file is written by its ``write(tmp)`` callable under a hidden temporary name beside its
   target, ``.NAME.tmp-PID@HOST-TOKEN.SUFFIX`` (the same folder, so the rename is atomic; the
   real suffix last, so writers that pick the format by extension still do).
3. The temporary must then exist and be non-empty: OpenImageIO and USD can report success with
   a truncated or empty file on a full disk, so a writer's word alone is not trusted. It is
   flushed to the disk (``fsync``, which also reports a late ``ENOSPC``), and given the mode
   ``0o666 & ~umask`` (``mkstemp`` would leave ``0o600``).
4. Only when every file of the call is complete are they renamed into place, then the folder
   is synced.

On any failure the temporaries are removed, the previous files stay as they were, and a
:class:`~usd_plugin.errors.MinwarpError` says in one line which file could not be written and
why (``No space left on device``, ``Permission denied``, ...).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import socket
from pathlib import Path
from typing import Callable, Iterable

from usd_plugin.errors import MinwarpError

Writer = Callable[[Path], object]
"""``write(tmp_path)``: writes the whole file at ``tmp_path`` (its return value is ignored)."""

_HOST = re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname()) or "localhost"
_STALE = re.compile(r"\.tmp-(\d+)@(.+)-[0-9a-f]{8}(?:\.[^.]*)?$")


def temp_name(final: Path, token: str, suffix: str | None = None) -> Path:
    """The hidden temporary beside ``final`` for writer token ``token`` (8 hex digits)."""
    suffix = final.suffix if suffix is None else suffix
    return final.with_name(f".{final.name}.tmp-{os.getpid()}@{_HOST}-{token}{suffix}")


def write_atomically(path, write: Writer) -> Path:
    """Write one file through ``write(tmp)`` and rename it onto ``path`` (module doc)."""
    return commit([(Path(path), write)])[0]


def commit(jobs: Iterable[tuple[Path, Writer]]) -> list[Path]:
    """Write every ``(final path, write(tmp))`` to its temporary, then rename them all into place.

    Returns the final paths in order. All or nothing: a failure before the renames leaves
    every target as it was; the renames themselves (within one folder each, after every file
    is complete and synced) fail only if a target turned into a folder meanwhile, and then the
    files this call already placed are removed.
    """
    jobs = [(Path(final), write) for final, write in jobs]
    token = secrets.token_hex(4)
    staged: list[tuple[Path, Path]] = []
    placed: list[Path] = []
    try:
        for final, _ in jobs:
            _prepare_folder(final)
            remove_stale(final)
        for final, write in jobs:
            tmp = temp_name(final, token)
            staged.append((tmp, final))
            try:
                write(tmp)
            except MinwarpError as err:
                reason = _strip_temp(str(err), tmp, final)
                raise MinwarpError(_one_line(f"{final}: cannot write ({reason}){_hint(final)}")) from None
            except OSError as err:
                raise _write_error(final, err) from None
            _seal(tmp, final)
        for tmp, final in staged:
            if final.is_dir():
                raise MinwarpError(f"{final}: is a folder")
            os.replace(tmp, final)
            placed.append(final)
        for folder in {final.parent for final in placed}:
            _sync_folder(folder)
    except BaseException as err:
        for p in placed:
            _unlink(p)
        for tmp, _ in staged:
            _remove(tmp)
        if isinstance(err, OSError):
            name = getattr(err, "filename", None)
            final_of = {str(tmp): final for tmp, final in staged}  # the user's file, never the temporary
            raise _write_error(final_of.get(str(name), Path(name) if name else jobs[0][0]), err) from None
        raise
    return placed


def remove_stale(final: Path) -> list[Path]:
    """Remove the temporaries of ``final`` whose writer process on this host is gone; those removed."""
    final = Path(final)
    removed = []
    try:
        entries = list(os.scandir(final.parent))
    except OSError:
        return removed
    prefix = f".{final.name}.tmp-"
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        m = _STALE.search(entry.name[len(f".{final.name}"):])
        if m is None or m.group(2) != _HOST or _alive(int(m.group(1))):
            continue
        _remove(Path(entry.path))
        removed.append(Path(entry.path))
    return removed


def temp_folder(final: Path) -> Path:
    """A fresh hidden folder beside ``final`` (for multi-file packing), cleaned like a temporary."""
    final = Path(final)
    _prepare_folder(final)
    remove_stale(final)
    folder = temp_name(final, secrets.token_hex(4), suffix=".d")
    try:
        folder.mkdir()
    except OSError as err:
        raise _write_error(final, err) from None
    return folder


def umask() -> int:
    """The process's file-mode creation mask (read without changing it for good)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# --- helpers --------------------------------------------------------------------------------------


def _prepare_folder(final: Path) -> None:
    if final.is_dir():
        raise MinwarpError(f"{final}: is a folder")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _write_error(final, err) from None
    if not os.access(final.parent, os.W_OK | os.X_OK):
        raise MinwarpError(f"{final}: folder {final.parent} is not writable")


def _seal(tmp: Path, final: Path) -> None:
    """Check that the writer left a whole file at ``tmp``, sync it and give it the umask's mode."""
    if tmp.is_dir():  # a packer that wrote a folder of files
        raise MinwarpError(f"{final}: the writer left a folder, not a file")
    try:
        size = tmp.stat().st_size
    except FileNotFoundError:
        raise MinwarpError(f"{final}: cannot write (the writer reported success but wrote no file){_hint(final)}") from None
    if size == 0:
        raise MinwarpError(f"{final}: cannot write (the writer left an empty file){_hint(final)}")
    try:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, 0o666 & ~umask())
    except OSError as err:
        raise _write_error(final, err) from None


def _sync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot sync a directory; the renames are done
    finally:
        os.close(fd)


def _write_error(final: Path, err: OSError) -> MinwarpError:
    reason = (err.strerror or os.strerror(err.errno)) if err.errno else str(err)
    return MinwarpError(_one_line(f"{final}: cannot write ({reason}){_hint(final)}"))


_LOW_SPACE = 16 << 20
"""Bytes free below which a failed write names the free space (a full disk is the usual cause)."""


def _hint(final: Path) -> str:
    """``; N KiB free on that file system; the previous file is kept`` as far as each is true."""
    hint = ""
    try:
        st = os.statvfs(final.parent)
        free = st.f_bavail * st.f_frsize
        if free < _LOW_SPACE:
            hint += f"; {free // 1024} KiB free on that file system"
    except OSError:
        pass
    if final.exists():
        hint += "; the previous file is kept"
    return hint


def _strip_temp(message: str, tmp: Path, final: Path) -> str:
    """A writer's message with the temporary names replaced by the file the user asked for."""
    message = message.replace(str(tmp), str(final))
    message = re.sub(r"\S*\.tmp-\d+@\S*", str(final), message)
    prefix = f"{final}: "
    while message.startswith(prefix):
        message = message[len(prefix):]
    return message


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        _unlink(p)


def _unlink(p: Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass
