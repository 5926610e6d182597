"""The studio's output folder: one subfolder per request, old ones removed, files served safely.

Every request that writes files (a prediction, a decode) gets a fresh subfolder named by a random
hex id. :meth:`Outputs.new` removes the folders beyond the newest ``keep_last`` and those older
than ``keep_seconds`` first, so the folder stays bounded however long the studio runs.
:meth:`Outputs.resolve` turns a file URL's path into a file of that folder or refuses it: only
``<id>/<name>`` with a plain name is looked up, and a symlink anywhere on the way, or a path that
resolves outside the folder, is refused, so no URL reaches another file of the machine.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import threading
import time
import uuid
from pathlib import Path

__all__ = ["Outputs", "PathRefused"]

_ID = re.compile(r"[0-9a-f]{32}")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


class PathRefused(ValueError):
    """A file URL path that does not name a file of the output folder (one-line reason)."""


class Outputs:
    """Request folders under ``root`` (created if missing)."""

    def __init__(self, root: Path, keep_last: int, keep_seconds: float):
        root.mkdir(parents=True, exist_ok=True)
        self.root = Path(os.path.realpath(root))
        self.keep_last = keep_last
        self.keep_seconds = keep_seconds
        self._lock = threading.Lock()

    def _folders(self) -> list[tuple[float, Path]]:
        out = []
        for p in self.root.iterdir():
            if _ID.fullmatch(p.name):
                try:
                    st = p.lstat()
                except FileNotFoundError:
                    continue
                if stat.S_ISDIR(st.st_mode):
                    out.append((st.st_mtime, p))
        return sorted(out, reverse=True)

    def cleanup(self, now: float | None = None, keep: int | None = None) -> list[Path]:
        """Remove the request folders beyond the newest ``keep`` (default ``keep_last``) or older
        than ``keep_seconds``."""
        now = time.time() if now is None else now
        keep = self.keep_last if keep is None else keep
        gone = []
        with self._lock:
            for k, (mtime, p) in enumerate(self._folders()):
                if k >= keep or now - mtime > self.keep_seconds:
                    shutil.rmtree(p, ignore_errors=True)
                    gone.append(p)
            for p in self.root.glob(".*.tmp"):
                # the decoder's temporary folder of a write whose worker was killed (time limit)
                try:
                    old = now - p.lstat().st_mtime > self.keep_seconds
                except FileNotFoundError:
                    continue
                if old and _ID.fullmatch(p.name[1:33]):
                    shutil.rmtree(p, ignore_errors=True)
                    gone.append(p)
        return gone

    def new(self) -> tuple[str, Path]:
        """A fresh request folder ``(id, path)``; old folders are cleaned up first."""
        self.cleanup(keep=self.keep_last - 1)  # with the new one, at most keep_last
        rid = uuid.uuid4().hex
        path = self.root / rid
        path.mkdir()
        return rid, path

    def url(self, rid: str, name: str) -> str:
        return f"/files/{rid}/{name}"

    def resolve(self, url_path: str) -> Path:
        """The file that ``<id>/<name>`` (a ``/files/`` URL's path, already percent-decoded) names.

        Raises :class:`PathRefused` for anything else: ``..``, an absolute path, more or fewer
        than two parts, a name with characters outside ``[A-Za-z0-9._-]`` or starting with a dot,
        a symlink (folder or file), something that is not a regular file, or a path whose real
        location is outside the output folder.
        """
        parts = url_path.split("/")
        if url_path.startswith("/") or "\\" in url_path or "\x00" in url_path or ".." in parts:
            raise PathRefused("file paths are <request id>/<file name> inside the studio's output folder")
        if len(parts) != 2 or not _ID.fullmatch(parts[0]) or not _NAME.fullmatch(parts[1]):
            raise PathRefused("file paths are <request id>/<file name> inside the studio's output folder")
        folder = self.root / parts[0]
        path = folder / parts[1]
        for p in (folder, path):
            try:
                st = p.lstat()
            except FileNotFoundError:
                raise FileNotFoundError(f"no such file {url_path} (outputs are kept for the latest requests only)") from None
            if stat.S_ISLNK(st.st_mode):
                raise PathRefused(f"{url_path} is a symbolic link; only the studio's own files are served")
        if not stat.S_ISREG(path.lstat().st_mode):
            raise PathRefused(f"{url_path} is not a file")
        real = Path(os.path.realpath(path))
        if real.parent.parent != self.root:
            raise PathRefused(f"{url_path} lies outside the studio's output folder")
        return real
