"""Atomic file output: every file the project writes goes through a temporary file in the
target's folder and a rename, so a crash or a bad input never leaves a half-written file.

:func:`atomic_write` takes a writer that fills a temporary path (for libraries that write to a
path themselves: trimesh, Pillow, rhino3dm); :func:`atomic_write_bytes` and
:func:`atomic_write_text` cover data already in memory. Results get the permissions a plain
``open()`` would give (``mkstemp`` alone would leave them 0600). The data is flushed to disk
(``fsync`` of the file, then of its folder) before the rename is reported done, so a power cut
leaves the old file or the new one, not an empty one.

:func:`atomic_dir` does the same for a set of files that belong together (a decoded result, a
renders folder): the set is written into a temporary folder beside the target and swapped in
whole with one atomic exchange, so a reader or a kill at any moment sees the old set or the new
one. Temporaries are named ``.<name>.<pid>.<random>.tmp``; one whose process is gone (a kill
that no ``finally`` could clean up) is removed by the next write to the same target.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Callable, Iterator

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_dir", "fsync_dir", "exchange_paths"]


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Flush a folder's entries (a rename into it) to disk; a no-op where folders cannot be opened."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems (and Windows) do not sync folders: the rename is still atomic
    finally:
        os.close(fd)


def _fsync_file(path: str | os.PathLike[str]) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _ordinary_mode(path: str | os.PathLike[str]) -> None:
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        _ordinary_mode(tmp)
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_bytes(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


# --- whole folders ---------------------------------------------------------------------------

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2  # Linux renameat2 flag
_RENAME_SWAP = 2  # macOS renamex_np flag


def _libc():
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True) if name else None


def exchange_paths(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Swap two existing paths in one atomic step; False where the system cannot (then nothing
    changed). Linux ``renameat2(RENAME_EXCHANGE)``, macOS ``renamex_np(RENAME_SWAP)``."""
    libc = _libc()
    if libc is None:
        return False
    fa, fb = os.fsencode(os.fspath(a)), os.fsencode(os.fspath(b))
    if sys.platform.startswith("linux") and hasattr(libc, "renameat2"):
        rc = libc.renameat2(_AT_FDCWD, fa, _AT_FDCWD, fb, ctypes.c_uint(_RENAME_EXCHANGE))
    elif sys.platform == "darwin" and hasattr(libc, "renamex_np"):
        rc = libc.renamex_np(fa, fb, ctypes.c_uint(_RENAME_SWAP))
    else:
        return False
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # the file system has no exchange
    raise OSError(err, os.strerror(err), os.fspath(b))


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries of earlier writes to ``path`` whose process is gone; returns them."""
    path = Path(path)
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.[A-Za-z0-9_]+\.tmp$")
    removed = []
    if not path.parent.is_dir():
        return removed
    for p in path.parent.iterdir():
        m = pattern.match(p.name)
        if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            _remove(p)
            removed.append(p)
    return removed


def swap_in_dir(new: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Put the complete folder ``new`` at ``path`` in one step; the old ``path`` goes away.

    With an exchange (Linux, macOS) a reader sees the old folder or the new one at every moment.
    Elsewhere the old folder is renamed aside first, so for an instant ``path`` is missing.
    """
    new, path = Path(new), Path(path)
    fsync_dir(new)
    try:
        os.rename(new, path)  # no folder there yet (or an empty one): a plain rename is atomic
        fsync_dir(path.parent)
        return
    except OSError as e:
        if e.errno not in (errno.EEXIST, errno.ENOTEMPTY, errno.EISDIR, errno.ENOTDIR):
            raise
    if not path.is_dir() or path.is_symlink():
        raise OSError(errno.ENOTDIR, f"{path} exists and is not a folder; move it away", str(path))
    if exchange_paths(new, path):
        fsync_dir(path.parent)
        _remove(new)  # now the old folder
        return
    old = new.with_name(new.name[: -len(".tmp")] + "old.tmp")
    os.rename(path, old)
    os.rename(new, path)
    fsync_dir(path.parent)
    _remove(old)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], carry: Callable[[Path], bool] | None = None) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; when the block ends normally it replaces
    ``path`` whole (:func:`swap_in_dir`). An exception (or a signal turned into one) removes the
    temporary folder and leaves ``path`` as it was.

    ``carry(file)`` names the files of the old folder that the new one keeps (hard links, so
    nothing is copied): files that are not part of the set being written, such as a
    description written beside a decoded result.
    """
    # The real folder: a symlinked target is replaced where it lives, the link stays.
    path = Path(os.path.realpath(path))
    cwd = Path(os.getcwd())
    if path == cwd or path in cwd.parents:
        raise OSError(errno.EBUSY, f"{path} is the current folder (or holds it) and is replaced whole; "
                      "write into a subfolder instead", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
        if carry is not None and path.is_dir():
            for f in path.iterdir():
                if (tmp / f.name).exists() or os.path.lexists(tmp / f.name) or not carry(f):
                    continue
                if f.is_symlink():
                    os.symlink(os.readlink(f), tmp / f.name)
                elif f.is_dir():
                    shutil.copytree(f, tmp / f.name, symlinks=True, copy_function=_link_or_copy)
                else:
                    _link_or_copy(f, tmp / f.name)
        swap_in_dir(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


def _link_or_copy(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask
