"""The studio's ASGI app (FastAPI): the page, its JSON API and the files of each request.

| route | answer |
|---|---|
| ``GET /`` | the page (``web/app/index.html``); three.js is served from ``web/node_modules`` under ``/vendor/three/`` |
| ``GET /api/health`` | ``{"status": "ok", "model": name or null, "model_state", "hint"}`` |
| ``GET /api/examples`` | the example skeletons: ``examples/*.json`` and the decoder's test shapes |
| ``GET /api/images``, ``GET /api/images/{name}`` | the test sketches of ``images_dir`` |
| ``POST /api/predict`` | multipart field ``image`` -> ``{"text", "status", "skeleton", "files"}`` |
| ``POST /api/decode`` | ``{"skeleton", "alpha", "thickness", "repair", "resolution"}`` -> ``{"report", "skeleton", "files"}`` |
| ``GET /files/{id}/{name}`` | a file of a request's output folder |

Every refusal is a 4xx answer ``{"error": one line}`` (400 bad request, 404 no such file, 413 body
too large, 422 refused by the decoder or the parser, 503 busy or no model, 504 decode past its
time limit); the server keeps serving.
"""

from __future__ import annotations

import asyncio
import json
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.concurrency import run_in_threadpool

from .decodes import DecodePool, DecodeTimeout, PoolBusy, WorkerDied
from .outputs import Outputs, PathRefused
from .predictor import NO_MODEL_HINT, ModelUnavailable, Predictor
from .settings import StudioSettings
from .worker import FILES, LATER_FILES

__all__ = ["create_app", "WEB_DIR", "BodyLimit"]

WEB_DIR = Path(__file__).with_name("web")
THREE_DIR = WEB_DIR / "node_modules" / "three"
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_MAX_LISTED_IMAGES = 500


def one_line(message: object, limit: int = 300) -> str:
    text = " ".join(str(message).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def error(status: int, message: object) -> JSONResponse:
    return JSONResponse({"error": one_line(message)}, status_code=status)


class BodyLimit:
    """ASGI middleware: a request body over ``limit`` bytes is answered 413 ``{"error"}``, from
    its Content-Length before anything is read, else as soon as the streamed bytes pass it."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        msg = f"request body over {self.limit / 1e6:g} MB; send a smaller image or skeleton"
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    too_big = int(v) > self.limit
                except ValueError:
                    return await error(400, "bad Content-Length header")(scope, receive, send)
                if too_big:
                    return await error(413, msg)(scope, receive, send)
        seen = 0
        started = False

        async def counted():
            nonlocal seen
            m = await receive()
            if m["type"] == "http.request":
                seen += len(m.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge()
            return m

        async def tracked_send(m):
            nonlocal started
            if m["type"] == "http.response.start":
                started = True
            await send(m)

        try:
            await self.app(scope, counted, tracked_send)
        except _TooLarge:
            if not started:
                await error(413, msg)(scope, receive, send)


class _TooLarge(Exception):
    pass


def _examples(settings: StudioSettings) -> list[dict[str, Any]]:
    from sketch2minsurf.decoder.examples import SKELETONS, grid16
    from sketch2minsurf.skeleton import SkeletonError, read_json_file, Skeleton

    out = []
    if settings.examples_dir is not None and settings.examples_dir.is_dir():
        for p in sorted(settings.examples_dir.glob("*.json")):
            try:
                out.append({"name": p.stem, "skeleton": Skeleton.from_dict(read_json_file(p)).to_dict()})
            except SkeletonError:
                continue  # a broken file in the folder is not the page's business
    for name, make in {**SKELETONS, "grid16": grid16}.items():
        out.append({"name": name, "skeleton": make().to_dict()})
    return out


def _listed_images(folder: Path | None) -> list[str]:
    if folder is None or not folder.is_dir():
        return []
    names = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES and p.is_file())
    return names[:_MAX_LISTED_IMAGES]


def _number(obj: dict, key: str, default: Any) -> Any:
    v = obj.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{key} must be a number, got {json.dumps(v)[:40]}")
    return v


def _written(later: dict[str, asyncio.Future], rid: str, future: asyncio.Future) -> None:
    """Forget a finished task writing a folder's download files (a failed one is tried again by
    the next GET)."""
    later.pop(rid, None)
    if not future.cancelled():
        future.exception()  # retrieved: the GETs waiting on it answered with it


def create_app(settings: StudioSettings) -> FastAPI:
    outputs = Outputs(settings.out_dir, settings.keep_last, settings.keep_seconds)
    predictor = Predictor(settings.model, settings.adapter, settings.version, settings.max_new_tokens, settings.max_nodes)
    state: dict[str, Any] = {}
    later: dict[str, asyncio.Future] = {}  # request id -> the task writing its download formats now

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        state["pool"] = DecodePool(settings.workers, settings.max_pending, settings.decode_timeout)
        predictor.start()
        try:
            yield
        finally:
            state["pool"].close()

    app = FastAPI(title="Sketch2MinSurf studio", lifespan=lifespan, docs_url=None, redoc_url=None)
    app.state.settings, app.state.outputs, app.state.predictor = settings, outputs, predictor
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException):
        return error(exc.status_code, exc.detail if exc.status_code != 404 else f"no such page {request.url.path}")

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError):
        parts = [f"{'.'.join(str(x) for x in e.get('loc', ())[1:]) or 'body'}: {e.get('msg')}" for e in exc.errors()]
        return error(400, "; ".join(parts) or "bad request")

    @app.exception_handler(Exception)
    async def crashed(request: Request, exc: Exception):
        # a bug, not bad input: still one line for the page, and the server goes on
        return error(500, f"internal error ({type(exc).__name__}: {exc}); please report it")

    @app.get("/api/health")
    async def health():
        return {"status": "ok", "model": predictor.name, "model_state": predictor.state,
                "hint": NO_MODEL_HINT if predictor.state == "none" else predictor.error}

    @app.get("/api/examples")
    async def examples():
        return {"examples": _examples(settings)}

    @app.get("/api/images")
    async def images():
        return {"images": _listed_images(settings.images_dir)}

    @app.get("/api/images/{name}")
    async def image(name: str):
        if name not in _listed_images(settings.images_dir):
            return error(404, f"no test image {name!r}; GET /api/images lists them")
        return FileResponse(settings.images_dir / name)

    @app.post("/api/predict")
    async def predict(image: UploadFile):
        rid, folder = outputs.new()
        upload = folder / "upload"
        with open(upload, "wb") as f:
            while chunk := await image.read(1 << 20):
                f.write(chunk)
        try:
            res = await run_in_threadpool(predictor.predict, upload, folder)
        except ModelUnavailable as e:
            return error(503, e)
        except ValueError as e:
            msg = str(e).replace(str(upload), image.filename or "the upload")
            return error(422 if "did not parse" in msg else 400, msg)
        files = {n: outputs.url(rid, n) for n in ("description.txt", "skeleton.json") if (folder / n).is_file()}
        return {**res, "files": files}

    @app.post("/api/decode")
    async def decode(request: Request):
        from sketch2minsurf.decoder.repair import clean_edges
        from sketch2minsurf.skeleton import Skeleton, SkeletonError

        body = await request.body()
        try:
            obj = json.loads(body)
        except RecursionError:
            return error(400, "request JSON nested too deeply; a skeleton nests three levels")
        except (ValueError, UnicodeDecodeError) as e:
            return error(400, f"the request body is not JSON ({e}); send {{\"skeleton\": {{...}}, \"alpha\": 0.6}}")
        if not isinstance(obj, dict) or "skeleton" not in obj:
            return error(400, "the request needs a JSON object with a \"skeleton\" key (docs/skeleton.md)")
        unknown = sorted(set(obj) - {"skeleton", "alpha", "thickness", "repair", "resolution"})
        if unknown:
            return error(400, f"unknown key {unknown[0]!r} (allowed: skeleton, alpha, thickness, repair, resolution)")
        try:
            alpha = _number(obj, "alpha", None)
            thickness = _number(obj, "thickness", None)
            resolution = obj.get("resolution")
            if resolution is not None and (isinstance(resolution, bool) or not isinstance(resolution, int)):
                raise ValueError("resolution must be an integer number of grid cells")
            repair = obj.get("repair", True)
            if not isinstance(repair, bool):
                raise ValueError("repair must be true or false")
        except ValueError as e:
            return error(400, e)
        sk = obj["skeleton"]
        try:
            # The skeleton rules, answered before a worker is asked; with repair, after the two
            # edge faults repair drops (as `s2ms decode --repair` reads a file).
            Skeleton.from_dict(clean_edges(sk)[0] if repair else sk)
        except SkeletonError as e:
            return error(400, f"bad skeleton: {e}")
        rid, folder = outputs.new()
        try:
            res = await state["pool"].decode(skeleton=sk, out=str(folder), alpha=alpha, thickness=thickness,
                                             repair=repair, resolution=resolution)
        except PoolBusy as e:
            return error(503, e)
        except DecodeTimeout as e:
            return error(504, e)
        except WorkerDied as e:
            return error(500, e)
        except ValueError as e:  # DecodeError, SkeletonError, RepairError: what the decoder refuses
            return error(422, e)
        # The other formats are written when one of them is first asked for (files()): a designer
        # decodes many times and downloads once, and the Rhino file alone costs more than a decode.
        files = {n: outputs.url(rid, n) for n in FILES if n in LATER_FILES or (folder / n).is_file()}
        return {**res, "files": files}

    @app.get("/files/{path:path}")
    async def files(path: str):
        rid, _, name = path.partition("/")
        if name in LATER_FILES:
            try:
                outputs.resolve(f"{rid}/report.json")  # a decode's folder, checked like any file URL
            except PathRefused as e:
                return error(400, e)
            except FileNotFoundError as e:
                return error(404, e)
            if not (outputs.root / rid / name).exists():
                if rid not in later:
                    later[rid] = asyncio.ensure_future(state["pool"].downloads(str(outputs.root / rid)))
                    later[rid].add_done_callback(lambda f, rid=rid: _written(later, rid, f))
                try:
                    await asyncio.shield(later[rid])
                except Exception as e:  # the decode's own files are still there; say why these are not
                    return error(500, f"the download files were not written: {e}")
        try:
            real = outputs.resolve(path)
        except PathRefused as e:
            return error(400, e)
        except FileNotFoundError as e:
            return error(404, e)
        return FileResponse(real, filename=real.name)

    if THREE_DIR.is_dir():
        app.mount("/vendor/three", StaticFiles(directory=THREE_DIR), name="three")
    app.mount("/", StaticFiles(directory=WEB_DIR / "app", html=True), name="page")
    return app
