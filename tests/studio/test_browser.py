"""The studio's page in a real browser: headless Debian chromium driven by Playwright.

One walk through the page's own controls: open an example skeleton, decode it, move a node with
the inspector and drag it with the mouse on the 3-D view's arrows (undo and redo each), decode again, download the Rhino file and read it back with
rhino3dm, add, retype and delete an edge, save the skeleton JSON, and keep a screenshot
(``out/test-artifacts/studio.png``, or ``$S2MS_TEST_ARTIFACTS``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from sketch2minsurf.studio.app import THREE_DIR

from .conftest import REPO, running, studio_settings

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

pytestmark = pytest.mark.slow

# Software WebGL (SwiftShader): the test machine has no GPU and no display.
BROWSER_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-sandbox"]


def _skip_reason() -> str | None:
    if not os.path.exists(CHROMIUM):
        return "chromium is not installed (scripts/setup.sh installs it: apt-get install -y chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    if not THREE_DIR.is_dir():
        return "three.js is not installed for the page (scripts/setup.sh runs npm ci in sketch2minsurf/studio/web)"
    return None


def artifacts_dir() -> Path:
    d = Path(os.environ.get("S2MS_TEST_ARTIFACTS", REPO / "out" / "test-artifacts"))
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.fixture
def page(tmp_path):
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with running(studio_settings(tmp_path / "out")) as (url, _), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        ctx = browser.new_context(viewport={"width": 1400, "height": 860}, accept_downloads=True)
        pg = ctx.new_page()
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        # generous: on a shared two-core machine at load 20 the first load alone passed 30 s
        pg.goto(url, timeout=180_000)
        pg.wait_for_function("window.studio && window.studio.ready", timeout=180_000)
        yield pg, errors
        browser.close()


def wait_decoded(pg, n: int) -> None:
    pg.wait_for_function(f"window.studio.decodes >= {n} || document.getElementById('status').className === 'error'",
                         timeout=240_000)
    status = pg.text_content("#status")
    assert pg.evaluate("window.studio.decodes") >= n, status


def test_the_page_edits_decodes_and_downloads(page, tmp_path):
    import rhino3dm
    from PIL import Image

    pg, errors = page
    assert "bash scripts/repro.sh" in pg.text_content("#model-line")  # no model here: one line says how
    assert pg.is_disabled("#predict")

    pg.select_option("#example", "ring")
    ring = json.loads((REPO / "examples" / "ring.json").read_text())
    assert pg.evaluate("window.studio.skeleton.nodes.length") == len(ring["nodes"])
    assert pg.locator("#overlay circle").count() == len(ring["nodes"])  # the 2-D overlay

    pg.click("#decode")
    wait_decoded(pg, 1)
    assert pg.evaluate("window.studio.shown.surface") > 100 and pg.evaluate("window.studio.shown.shell") > 100
    assert "genus" in pg.text_content("#report") and "watertight" in pg.text_content("#report")

    # move node 0 with the page's inspector; undo and redo it
    x0 = ring["nodes"][0]["x"]
    pg.select_option("#node-select", "0")
    pg.fill("#node-x", str(x0 - 0.1))
    pg.press("#node-x", "Enter")
    moved = pg.evaluate("window.studio.skeleton.nodes[0].x")
    assert moved == pytest.approx(x0 - 0.1)
    assert pg.is_visible("#stale")
    pg.click("#undo")
    assert pg.evaluate("window.studio.skeleton.nodes[0].x") == pytest.approx(x0)
    pg.click("#redo")
    assert pg.evaluate("window.studio.skeleton.nodes[0].x") == pytest.approx(x0 - 0.1)

    # drag the selected node's X arrow (TransformControls) with the mouse: x grows, y and z stay
    pg.select_option("#node-select", "0")
    before = pg.evaluate("window.studio.skeleton.nodes[0]")
    for off in (0.2, 0.15, 0.25):  # a point on the arrow's shaft, beside the node
        sx, sy = pg.evaluate(f"window.studio.project({before['x']} + {off}, {before['y']}, {before['z']})")
        pg.mouse.move(sx, sy)
        pg.mouse.down()
        pg.mouse.move(sx + 30, sy, steps=4)
        pg.mouse.move(sx + 60, sy, steps=4)
        pg.mouse.up()
        after = pg.evaluate("window.studio.skeleton.nodes[0]")
        if after["x"] != before["x"]:
            break
    assert after["x"] > before["x"] + 0.02, (before, after)
    assert (after["y"], after["z"]) == (before["y"], before["z"])
    pg.click("#undo")  # one drag is one undo step
    assert pg.evaluate("window.studio.skeleton.nodes[0]") == before
    pg.click("#redo")
    dragged = pg.evaluate("window.studio.skeleton.nodes[0]")
    assert dragged == after

    pg.click("#decode")
    wait_decoded(pg, 2)
    assert not pg.is_visible("#stale")

    with pg.expect_download() as dl:
        pg.click('#downloads a[data-file="surface.3dm"]')
    path = tmp_path / "surface.3dm"
    dl.value.save_as(path)
    model = rhino3dm.File3dm.Read(str(path))
    layers = {ly.Index: ly.Name for ly in model.Layers}
    assert {"surface", "solid", "skeleton solid edges", "skeleton nodes"} <= set(layers.values())
    meshes = [o.Geometry for o in model.Objects if layers[o.Attributes.LayerIndex] == "surface"]
    assert meshes and meshes[0].Faces.Count > 0
    # the Rhino file holds the moved skeleton
    sk = json.loads(model.Strings["sketch2minsurf.skeleton"])
    assert sk["nodes"][0]["x"] == pytest.approx(dragged["x"]) and dragged["x"] != pytest.approx(x0)

    shot = artifacts_dir() / "studio.png"
    pg.screenshot(path=str(shot))
    # the 3-D view really drew the surface (WebGL works): its centre is not all background
    box = pg.locator("#viewport").bounding_box()
    img = Image.open(shot).convert("L").crop((int(box["x"]), int(box["y"]), int(box["x"] + box["width"]), int(box["y"] + box["height"])))
    lo, hi = img.getextrema()
    assert hi - lo > 60, "the 3-D view looks empty"

    # add a node joined to node 2, make the new edge virtual with the merge operator, delete it
    n, m = len(ring["nodes"]), len(ring["edges"])
    pg.select_option("#node-select", "2")
    pg.click("#add-node")
    assert pg.evaluate("window.studio.skeleton.nodes.length") == n + 1
    assert pg.evaluate("window.studio.skeleton.edges.length") == m + 1
    pg.select_option("#edge-select", str(m))
    pg.select_option("#edge-type", "virtual")
    pg.select_option("#edge-operator", "merge")
    assert pg.evaluate(f"window.studio.skeleton.edges[{m}]") == {"source": 2, "target": n, "type": "virtual", "operator": "merge"}
    pg.select_option("#node-select", str(n))
    pg.click("#delete")
    assert pg.evaluate("[window.studio.skeleton.nodes.length, window.studio.skeleton.edges.length]") == [n, m]
    # size through the inspector
    pg.select_option("#node-select", "1")
    pg.fill("#node-size", "0.1")
    pg.press("#node-size", "Enter")
    assert pg.evaluate("window.studio.skeleton.nodes[1].size") == pytest.approx(0.1)

    with pg.expect_download() as dl:
        pg.click("#save")
    saved = json.loads(Path(dl.value.path()).read_text())
    assert saved == pg.evaluate("window.studio.skeleton")

    # a skeleton the decoder cannot take: the page shows the one-line error and stays usable
    pg.fill("#node-size", "0")
    pg.press("#node-size", "Enter")
    pg.uncheck("#repair")
    pg.click("#decode")
    pg.wait_for_function("document.getElementById('status').className === 'error'", timeout=240_000)
    assert "size" in pg.text_content("#status")
    assert errors == []
