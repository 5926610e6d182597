"""A real studio server on 127.0.0.1 (uvicorn in a thread of the test process, on a free port)."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from sketch2minsurf.studio.settings import StudioSettings

REPO = Path(__file__).resolve().parents[2]


@contextmanager
def running(settings: StudioSettings):
    """``(base url, app)`` of a uvicorn server running the studio until the block ends."""
    import uvicorn

    from sketch2minsurf.studio.app import create_app

    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    for _ in range(600):  # a count of 0.05 s waits, not a deadline
        if server.started:
            break
        if not thread.is_alive():
            raise RuntimeError("the studio server did not start")
        time.sleep(0.05)
    else:
        raise RuntimeError("the studio server did not start within 30 s")
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def studio_settings(out: Path, **kw) -> StudioSettings:
    return StudioSettings(out_dir=out, examples_dir=REPO / "examples", **kw)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One real server without a model for a test module: ``(url, app)``."""
    with running(studio_settings(tmp_path_factory.mktemp("studio"), max_body_bytes=1_000_000)) as s:
        yield s
