"""Fixtures for the orchestration tests: a throw-away copy of the repository and a real Prefect
server on 127.0.0.1.

The pipeline never runs in the developer's tree: ``repo_copy`` copies the working tree as git
sees it (tracked files and untracked ones that are not ignored, so ``data/``, ``mlruns/`` and
``.venv/`` stay behind) plus ``.dvc/`` without its cache, into a temporary folder, and marks it
``core.no_scm`` for DVC. ``prefect_server`` starts ``prefect server start`` there with its own
``PREFECT_HOME`` and a free port, and stops it by the process group it created, in a finally.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TINY_PARAMS = "tests/orchestration/params.tiny.yaml"


def copy_repo(dst: Path) -> Path:
    """Copy the working tree (as git lists it) and .dvc/ (config only) into ``dst``."""
    res = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, capture_output=True, check=True,
    )
    for rel in filter(None, res.stdout.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():  # a tracked file deleted in the working tree is left out
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    shutil.copytree(ROOT / ".dvc", dst / ".dvc", ignore=shutil.ignore_patterns("cache", "tmp", "config.local"), dirs_exist_ok=True)
    run([sys.executable, "-m", "dvc", "config", "--local", "core.no_scm", "true"], cwd=dst)
    return dst


@pytest.fixture
def repo_copy(tmp_path: Path) -> Path:
    return copy_repo(tmp_path / "repo")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def base_env(**extra: str) -> dict[str, str]:
    """This interpreter's bin first, no telemetry, no UI, no inherited Prefect profile."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(
        PATH=f"{BIN}{os.pathsep}{env.get('PATH', '')}",
        MLFLOW_DISABLE_TELEMETRY="true",
        DO_NOT_TRACK="1",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_UI_ENABLED="false",
        OMP_NUM_THREADS="1",
    )
    env.update(extra)
    return env


def run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 120) -> str:
    """Run a command; a non-zero exit fails the test with its output."""
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(cmd)} exited {res.returncode}:\n{res.stdout}\n{res.stderr}"
    return res.stdout + res.stderr


def stop(proc: subprocess.Popen[Any], grace: float = 15) -> None:
    """Stop a process started with start_new_session, and its children, by its group id."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
    except ProcessLookupError:
        pass


def api(url: str, path: str, body: dict[str, Any] | None = None) -> Any:
    """GET (or POST ``body`` to) the Prefect REST API and decode the JSON answer."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url + path, data=data, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or "null")


@contextmanager
def prefect_server(home: Path, log: Path, start_timeout: float = 150) -> Iterator[dict[str, str]]:
    """A Prefect server on 127.0.0.1 and a free port; yields the env that points at it."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/api"
    env = base_env(PREFECT_HOME=str(home), PREFECT_API_URL=url)
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )
    try:
        deadline = time.monotonic() + start_timeout
        while True:
            if proc.poll() is not None:
                pytest.fail(f"prefect server exited {proc.returncode}:\n{log.read_text()[-3000:]}")
            try:
                api(url, "/health")
                break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                if time.monotonic() > deadline:
                    pytest.fail(f"prefect server not up after {start_timeout} s:\n{log.read_text()[-3000:]}")
                time.sleep(0.5)
        yield env
    finally:
        stop(proc)


@pytest.fixture(scope="session")
def prefect_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """One Prefect server for the session's orchestration tests (starting one costs ~30 s)."""
    home = tmp_path_factory.mktemp("prefect")
    with prefect_server(home, home / "server.log") as env:
        yield env
