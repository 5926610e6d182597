"""``s2ms studio``: start the designer's studio on a local uvicorn server (registered by
``sketch2minsurf.cli``; FastAPI, uvicorn and the model load only when the command runs)."""

from __future__ import annotations

from pathlib import Path
from typing import NoReturn, Optional

import typer

__all__ = ["studio_command"]


def fail(message: str) -> NoReturn:
    """One ``error:`` line on stderr and exit status 2 (docs/cli.md)."""
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(2)


def studio_command(
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on (the studio is meant for this machine)"),
    port: int = typer.Option(8765, "--port", help="port to listen on", min=0, max=65535),
    model: Optional[Path] = typer.Option(None, "--model", help="base model folder (default: the best row's, data/models/..., if made)"),
    adapter: Optional[Path] = typer.Option(None, "--adapter", help="LoRA adapter folder, or a training folder with train.json"),
    version: str = typer.Option("v4", "--version", "-v", help="description version the model writes (v3 or v4)"),
    images: Optional[Path] = typer.Option(None, "--images", help="folder of test sketches to offer (default: data/renders/images/test)"),
    out: Optional[Path] = typer.Option(None, "--out", help="folder for the requests' files (default: a new temporary folder)"),
    workers: int = typer.Option(2, "--workers", help="decoder processes", min=1),
    decode_timeout: float = typer.Option(60.0, "--decode-timeout", help="seconds before a decode is cancelled"),
    open_browser: bool = typer.Option(False, "--open", help="open the page in the default browser"),
) -> None:
    """The designer's studio: sketch to skeleton to surface in the browser (README, for designers)."""
    import tempfile

    from ..description import VERSIONS
    from .settings import StudioSettings, default_model

    if version not in VERSIONS:
        fail(f"unknown version {version!r}; use one of {', '.join(VERSIONS)}")
    if VERSIONS[version].frame != "camera":
        fail(f"version {version} writes the relative frame; the studio draws and decodes camera-frame skeletons (use v3 or v4)")
    root = Path.cwd()
    if model is None and adapter is None:
        model, adapter = default_model(root)
    for p, what in ((model, "--model"), (adapter, "--adapter")):
        if p is not None and not p.is_dir():
            fail(f"{what} {p}: no such folder")
    if images is None and (root / "data/renders/images/test").is_dir():
        images = root / "data/renders/images/test"
    if images is not None and not images.is_dir():
        fail(f"--images {images}: no such folder")
    if out is None:
        out = Path(tempfile.mkdtemp(prefix="s2ms-studio-"))
    try:
        settings = StudioSettings(out_dir=out, model=model, adapter=adapter, version=version, images_dir=images,
                                  examples_dir=root / "examples", workers=workers, max_pending=max(8, 2 * workers),
                                  decode_timeout=decode_timeout)
    except ValueError as e:
        fail(str(e))
    import uvicorn

    from .app import THREE_DIR, create_app

    if not THREE_DIR.is_dir():
        typer.echo(f"warning: {THREE_DIR} is missing; the 3-D view needs it: run bash scripts/setup.sh (npm ci)", err=True)
    app = create_app(settings)
    url = f"http://{host}:{port}/"
    typer.echo(f"studio at {url} (model: {settings.model or 'none'}; files in {settings.out_dir}); Ctrl-C stops it", err=True)
    if open_browser:
        import threading
        import webbrowser

        threading.Timer(1.0, webbrowser.open, args=(url,)).start()
    try:
        uvicorn.run(app, host=host, port=port, log_level="warning")
    except OSError as e:
        fail(f"cannot listen on {host}:{port} ({e.strerror or e}); choose another --port")
