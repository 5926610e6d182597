"""The studio's JSON API on a real uvicorn server: answers, refusals, path escapes, load."""

from __future__ import annotations

import http.client
import io
import json
import os
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

from sketch2minsurf.decoder.examples import grid16
from sketch2minsurf.studio.outputs import Outputs, PathRefused

from .conftest import REPO, running, studio_settings

RING = json.loads((REPO / "examples" / "ring.json").read_text())


def png_bytes() -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("L", (64, 64), 255).save(buf, format="PNG")
    return buf.getvalue()


def raw_get(url: str, path: str) -> tuple[int, dict]:
    """GET with the path sent exactly as written (httpx would normalise ``..`` away)."""
    u = urlsplit(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=30)
    c.putrequest("GET", path, skip_accept_encoding=True)
    c.endheaders()
    r = c.getresponse()
    body = r.read()
    c.close()
    try:
        return r.status, json.loads(body)
    except ValueError:
        return r.status, {"raw": body[:200]}


def assert_one_line_error(r: httpx.Response, status: int, *words: str) -> str:
    assert r.status_code == status, r.text
    msg = r.json()["error"]
    assert "\n" not in msg and 0 < len(msg) <= 300
    for w in words:
        assert w in msg, msg
    return msg


def test_health_without_a_model_says_how_to_get_one(server):
    url, _ = server
    h = httpx.get(f"{url}/api/health").json()
    assert h["status"] == "ok" and h["model"] is None and h["model_state"] == "none"
    assert "bash scripts/repro.sh" in h["hint"]


def test_page_and_three_js_are_served_locally(server):
    url, _ = server
    page = httpx.get(f"{url}/")
    assert page.status_code == 200 and '"three": "/vendor/three/build/three.module.js"' in page.text
    assert "http://" not in page.text and "https://" not in page.text  # no CDN
    three = httpx.get(f"{url}/vendor/three/build/three.module.js")
    assert three.status_code == 200
    assert httpx.get(f"{url}/vendor/three/examples/jsm/controls/TransformControls.js").status_code == 200
    # what is served is the version the lock file pins
    lock = json.loads((REPO / "sketch2minsurf/studio/web/package-lock.json").read_text())
    minor = lock["packages"]["node_modules/three"]["version"].split(".")[1]
    assert f"const REVISION = '{minor}';" in httpx.get(f"{url}/vendor/three/build/three.core.js").text


def test_examples_are_valid_skeletons(server):
    from sketch2minsurf.skeleton import Skeleton

    url, _ = server
    ex = httpx.get(f"{url}/api/examples").json()["examples"]
    names = [e["name"] for e in ex]
    assert "ring" in names and "grid16" in names
    for e in ex:
        Skeleton.from_dict(e["skeleton"])


@pytest.mark.parametrize(
    "body, words",
    [
        ({"skeleton": {"nodes": [], "edges": []}}, ("bad skeleton", "no nodes")),
        ({"skeleton": {"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.1}], "edges": [{"source": 0, "target": 5, "type": "solid"}]}},
         ("edge 0", "out of range")),
        ({"skeleton": {"nodes": [{"x": 1e300, "y": 0, "z": 0, "size": 0.1}], "edges": []}}, ("bound",)),
        ({"skeleton": RING, "alpha": "high"}, ("alpha must be a number",)),
        ({"skeleton": RING, "colour": 1}, ("unknown key 'colour'",)),
        ({"skeleton": RING, "repair": "yes"}, ("repair must be true or false",)),
        ({"nodes": []}, ('"skeleton" key',)),
    ],
)
def test_bad_skeletons_are_400_with_one_line(server, body, words):
    url, _ = server
    assert_one_line_error(httpx.post(f"{url}/api/decode", json=body), 400, *words)


def test_not_json_and_too_deep_are_400(server):
    url, _ = server
    assert_one_line_error(httpx.post(f"{url}/api/decode", content=b"{nodes"), 400, "not JSON")
    deep = b'{"skeleton":' + b"[" * 100000 + b"]" * 100000 + b"}"
    assert_one_line_error(httpx.post(f"{url}/api/decode", content=deep), 400, "nested too deeply")


@pytest.mark.slow
def test_a_skeleton_the_decoder_refuses_is_422(server):
    url, _ = server
    sk = {"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.1}, {"x": 1, "y": 0, "z": 0, "size": 0}],
          "edges": [{"source": 0, "target": 1, "type": "solid"}]}
    msg = assert_one_line_error(httpx.post(f"{url}/api/decode", json={"skeleton": sk, "repair": False}, timeout=120), 422)
    assert "size" in msg and "node 1" in msg


def test_predict_refuses_what_is_not_an_image(server):
    url, _ = server
    r = httpx.post(f"{url}/api/predict", files={"image": ("sketch.png", b"not an image at all", "image/png")})
    assert_one_line_error(r, 400, "sketch.png", "not a readable image")
    assert_one_line_error(httpx.post(f"{url}/api/predict", data={"x": "1"}), 400, "image")


def test_predict_without_a_model_is_503_with_the_hint(server):
    url, _ = server
    r = httpx.post(f"{url}/api/predict", files={"image": ("sketch.png", png_bytes(), "image/png")})
    assert_one_line_error(r, 503, "bash scripts/repro.sh")


def test_bodies_over_the_limit_are_413_and_the_server_keeps_serving(server):
    url, _ = server  # this module's server allows 1 MB
    big = b"x" * 1_200_000
    assert_one_line_error(httpx.post(f"{url}/api/decode", content=big), 413, "over 1 MB")
    r = httpx.post(f"{url}/api/predict", files={"image": ("big.png", big, "image/png")})
    assert_one_line_error(r, 413, "over 1 MB")

    def chunks():  # no Content-Length: counted as it streams
        for _ in range(12):
            yield b"y" * 100_000

    assert_one_line_error(httpx.post(f"{url}/api/decode", content=chunks()), 413, "over 1 MB")
    assert httpx.get(f"{url}/api/health").json()["status"] == "ok"


@pytest.mark.parametrize(
    "path",
    [
        "/files/../../../../etc/passwd",
        "/files/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        "/files/%2E%2E%2F%2E%2E%2Fetc%2Fpasswd",
        "/files//etc/passwd",
        "/files/%2Fetc%2Fpasswd",
        "/files/..%5C..%5Cetc%5Cpasswd",
        "/files/0123456789abcdef0123456789abcdef/../../x",
        "/files/0123456789abcdef0123456789abcdef/surface.3dm",
        "/files/..%2Fsurface.3dm",
    ],
)
def test_file_urls_cannot_escape_the_output_folder(server, path):
    url, _ = server
    status, body = raw_get(url, path)
    assert status in (400, 404), (status, body)
    assert "root:" not in json.dumps(body)


def test_symlinks_in_the_output_folder_are_not_followed(server, tmp_path):
    url, app = server
    outputs: Outputs = app.state.outputs
    secret = tmp_path / "secret.txt"
    secret.write_text("secret")
    rid, folder = outputs.new()
    os.symlink(secret, folder / "report.json")
    (folder / "ok.txt").write_text("fine")
    link_rid = "f" * 32
    os.symlink(folder, outputs.root / link_rid)
    assert raw_get(url, f"/files/{rid}/ok.txt")[0] == 200
    status, body = raw_get(url, f"/files/{rid}/report.json")
    assert status == 400 and "symbolic link" in body["error"]
    status, body = raw_get(url, f"/files/{link_rid}/ok.txt")
    assert status == 400 and "symbolic link" in body["error"]
    with pytest.raises(PathRefused):
        outputs.resolve(f"{rid}/.hidden")
    os.unlink(outputs.root / link_rid)


def test_old_output_folders_are_cleaned_up(tmp_path):
    out = Outputs(tmp_path / "out", keep_last=3, keep_seconds=3600)
    made = [out.new()[1] for _ in range(3)]
    assert all(p.is_dir() for p in made)
    now = time.time()
    for k, p in enumerate(made):  # distinct ages, oldest first
        os.utime(p, (now - 100 + k, now - 100 + k))
    newest = out.new()[1]  # a fourth: the oldest goes, so that three remain
    left = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert left == sorted(p.name for p in made[1:] + [newest])
    old = out.new()[1]
    os.utime(old, (now - 7200, now - 7200))  # newest by count, but older than an hour
    out.cleanup()
    assert not old.exists() and sum(1 for _ in (tmp_path / "out").iterdir()) <= 3


@pytest.mark.slow
def test_decode_answers_a_report_and_every_download(server):
    import rhino3dm

    url, _ = server
    r = httpx.post(f"{url}/api/decode", json={"skeleton": RING, "alpha": 0.6, "repair": True}, timeout=120)
    assert r.status_code == 200, r.text
    res = r.json()
    rep = res["report"]
    assert rep["genus"] == rep["expected"]["genus"] == 1 and rep["edge_manifold"] and rep["solid"]["watertight"]
    assert rep["repair"] == [] and res["skeleton"]["nodes"] == RING["nodes"]
    want = {"surface.3dm", "surface.glb", "solid.glb", "surface.obj", "solid.obj", "surface.stl", "solid.stl",
            "surface.ply", "solid.ply", "skeleton.json", "report.json"}
    assert set(res["files"]) == want
    for name, link in res["files"].items():
        got = httpx.get(url + link, timeout=120)
        assert got.status_code == 200 and len(got.content) > 0, name
    f3 = httpx.get(url + res["files"]["surface.3dm"], timeout=120).content
    model = rhino3dm.File3dm.FromByteArray(f3)
    assert {"surface", "solid", "skeleton nodes"} <= {ly.Name for ly in model.Layers}


@pytest.mark.slow
def test_health_answers_within_100_ms_while_four_decodes_run(tmp_path):
    sk = grid16().to_dict()
    with running(studio_settings(tmp_path, workers=2)) as (url, _):
        httpx.get(f"{url}/api/health")
        results = []

        def one():
            results.append(httpx.post(f"{url}/api/decode", json={"skeleton": sk}, timeout=300).status_code)

        threads = [threading.Thread(target=one) for _ in range(4)]
        for t in threads:
            t.start()
        time.sleep(0.5)
        with httpx.Client() as c:
            c.get(f"{url}/api/health")
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                assert c.get(f"{url}/api/health").status_code == 200
                times.append(time.perf_counter() - t0)
                time.sleep(0.1)
            busy = len(results) < 4  # the decodes were still running while health answered
        for t in threads:
            t.join()
    assert busy, "the four decodes ended before health was asked; the test measured nothing"
    assert results == [200] * 4
    assert max(times) < 0.1, times


@pytest.mark.slow
def test_a_decode_past_the_time_limit_is_cancelled_and_the_server_goes_on(tmp_path):
    with running(studio_settings(tmp_path, workers=1, decode_timeout=1.0)) as (url, _):
        t0 = time.perf_counter()
        # a 200-cell grid takes far more than a second (docs/decoder.md: 256 cells take 98 s)
        r = httpx.post(f"{url}/api/decode", json={"skeleton": RING, "resolution": 200}, timeout=120)
        took = time.perf_counter() - t0
        assert_one_line_error(r, 504, "1 s limit", "cancelled")
        assert took < 30  # cancelled, not waited for
        assert httpx.get(f"{url}/api/health").json()["status"] == "ok"
        refused = httpx.post(f"{url}/api/decode", json={"skeleton": {"nodes": []}})
        assert refused.status_code == 400
