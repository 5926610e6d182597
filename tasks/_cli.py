"""What every stage's command line does with bad input: one ``error: ...`` line on stderr and
exit status 2 (docs/cli.md), instead of a traceback; the lock that keeps two runs of a
stage from writing the same output folder; and the two lines that frame every stage's log.

On stdout a stage says first what it will do (``renders: rendering every subject of
data/subjects into data/renders``) and last what it made, with the time it took (``renders:
made data/renders: 9 of 9 subjects rendered, 0 failed, on 1 worker(s) (41.2 s)``). Between
them come its progress lines on stderr (:mod:`sketch2minsurf.progress`). stdout is made
line-buffered, so that in a log file (``dvc repro > log``) the lines of both streams stay in
order.

The lock is ``.<name>.lock`` beside the output folder (``data/.renders.lock`` for
``data/renders``), held with ``flock`` for the whole run and holding the run's PID. The kernel
drops a ``flock`` when its process dies, however it dies, so:

- a run that finds the lock held (an earlier run still working, e.g. an orphan left when only
  ``dvc repro`` was killed) refuses with one line naming that PID, and writes nothing;
- a run that finds the file but not the lock knows the earlier run died midway; a stage that
  cannot resume (``clean_stale``) then removes the partial output and starts clean, one that can
  (training, from its checkpoints) goes on from it.

A run that ends, well or with an error, removes its lock file.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

from sketch2minsurf.settings import load_section, read_params

__all__ = ["run_stage", "read_params", "load_section", "stage_lock", "StageBusy"]


class StageBusy(RuntimeError):
    """Another live run holds the output folder's lock."""


def lock_path(out: str | os.PathLike[str]) -> Path:
    out = Path(os.path.abspath(out))
    return out.parent / f".{out.name}.lock"


@contextlib.contextmanager
def stage_lock(out: str | os.PathLike[str], clean_stale: bool = False) -> Iterator[Path]:
    """Hold the lock of output folder ``out`` for the block (see the module docstring)."""
    import fcntl

    out = Path(out)
    path = lock_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            pid = _read_pid(path)
            raise StageBusy(
                f"{out} is being written by another run (pid {pid or 'unknown'}, lock {path}); "
                f"wait for it to finish or stop it (kill {pid or '<pid>'}), then run again"
            ) from None
        # The file may have been removed by the run that held it just before we locked it: then
        # our lock is on a dead inode, and a third run could lock a new file. Lock again.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        stale = os.read(fd, 64).decode("ascii", "replace").strip()
        if stale:
            what = ("removed its partial output, starting clean" if clean_stale
                    else "starting again (this stage resumes or replaces what it left)")
            print(f"note: an earlier run on {out} (pid {stale.split()[0]}) did not finish; {what}", file=sys.stderr)
            if clean_stale and out.exists():
                if out.is_dir() and not out.is_symlink():
                    shutil.rmtree(out)
                else:
                    out.unlink()
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        os.fsync(fd)
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)


def _read_pid(path: Path) -> str | None:
    try:
        text = path.read_text(encoding="ascii", errors="replace").split()
    except OSError:
        return None
    return text[0] if text and text[0].isdigit() else None


def run_stage(body: Callable[[], object], errors: tuple[type[BaseException], ...] = (ValueError,),
              out: str | os.PathLike[str] | None = None, clean_stale: bool = False, *,
              start: str | None = None) -> int:
    """Run a stage's body; ``errors`` (bad params or data) become one line and status 2.

    ``start`` is the stage's first line (what it will do); a string the body returns is its last
    (what it made), printed with the seconds it took (``made <out>`` when it returns nothing).
    With ``out`` (the stage's output folder) the body runs under :func:`stage_lock`; a live
    earlier run is refused with one line and status 2.
    """
    with contextlib.suppress(AttributeError, ValueError):
        sys.stdout.reconfigure(line_buffering=True)  # type: ignore[union-attr]
    from sketch2minsurf.progress import quiet_library_bars

    quiet_library_bars()
    if start:
        print(start, flush=True)
    t0 = time.perf_counter()
    try:
        with stage_lock(out, clean_stale) if out is not None else contextlib.nullcontext():
            made = body()
    except StageBusy as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except errors as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    if start or made:
        what = made if isinstance(made, str) and made else f"made {out}" if out is not None else "done"
        name = start.split(":", 1)[0] + ": " if start and ":" in start else ""  # the stage's name, as in start
        print(f"{name}{what} ({time.perf_counter() - t0:.1f} s)", flush=True)
    return 0
