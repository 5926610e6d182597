"""Benchmark of the designer's studio, through a real browser on a real server.

Run on demand (it is not a test)::

    python -m benchmarks.bench_studio [--model DIR --adapter DIR] [--images DIR] [--repeats 5]

It starts ``s2ms studio`` on a free port of 127.0.0.1 (its own process, as a designer runs it),
waits for the model, and drives the page in headless Debian chromium (Playwright,
``executable_path``) to measure, each ``--repeats`` times:

* **page interactive**: navigation start to the page's ``ready`` flag (three.js loaded, the 3-D
  view drawing, examples and test images listed), a fresh page each time;
* **16-node decode round trip**: the Decode button's request to the surface and shell shown in
  the 3-D view (the page's own ``performance.now()`` around it) for the decoder's 16-node
  benchmark skeleton ``grid16``; the first decode of the session is reported apart (warm-up);
  the decoder's own ``report["seconds"]`` is printed beside it, so the studio's share (HTTP, the
  pool, writing the files, loading and drawing the GLB meshes) shows even on a busy machine;
* **predict round trip**: a test sketch handed to the page's file input to the predicted skeleton
  drawn (upload, generation under the grammar, parsing), one different sketch per repeat.

Medians and ranges are printed as a table with the machine's load average before and after,
since this machine is shared; ``--json FILE`` writes the raw figures.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
BROWSER_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-sandbox"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(args, out: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    cmd = [sys.executable, "-m", "sketch2minsurf.cli", "studio", "--port", str(port), "--out", str(out)]
    if args.model:
        cmd += ["--model", str(args.model)]
    if args.adapter:
        cmd += ["--adapter", str(args.adapter)]
    if args.images:
        cmd += ["--images", str(args.images)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}"
    for _ in range(1200):  # 0.1 s polls
        if proc.poll() is not None:
            raise SystemExit(f"error: the studio exited: {proc.stderr.read()}")
        try:
            h = httpx.get(f"{url}/api/health", timeout=1).json()
            if h["model_state"] != "loading":
                return proc, url
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.terminate()
    raise SystemExit("error: the studio did not come up with its model within 120 s of polls")


def save_screenshot(pg, path: Path) -> None:
    """The page as a small PNG for the README (fewer colours keep the file small)."""
    from PIL import Image

    raw = path.with_suffix(".full.png")
    pg.screenshot(path=str(raw))
    img = Image.open(raw).convert("RGB")
    img = img.resize((1100, round(img.height * 1100 / img.width)), Image.LANCZOS)
    img.quantize(colors=64, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    raw.unlink()


def summary(xs: list[float]) -> str:
    if not xs:
        return "-"
    return f"{statistics.median(xs):.2f} s (range {min(xs):.2f}-{max(xs):.2f}, n={len(xs)})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, help="base model folder (default: the studio's own default)")
    ap.add_argument("--adapter", type=Path, help="adapter or training folder")
    ap.add_argument("--images", type=Path, help="folder of test sketches (default: the studio's own default)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path, help="also write the raw figures here")
    ap.add_argument("--screenshot", type=Path,
                    help="at the end, decode the last prediction and save the page here (PNG, 1100 pixels wide, 64 colours)")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from sketch2minsurf.studio.app import THREE_DIR

    if not THREE_DIR.is_dir():
        raise SystemExit(f"error: {THREE_DIR} is missing, so the page cannot draw: run bash scripts/setup.sh (npm ci)")

    load_before = os.getloadavg()
    res: dict[str, list[float]] = {"interactive": [], "decode_first": [], "decode": [], "decoder_seconds": [], "predict": []}
    with tempfile.TemporaryDirectory(prefix="s2ms-bench-studio-") as tmp:
        proc, url = start_server(args, Path(tmp))
        try:
            health = httpx.get(f"{url}/api/health").json()
            images = httpx.get(f"{url}/api/images").json()["images"]
            overlays = [n for n in images if n.endswith("_overlay.png")] or images
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
                ctx = browser.new_context(viewport={"width": 1400, "height": 860})
                pg = None
                for _ in range(args.repeats):
                    if pg is not None:
                        pg.close()
                    pg = ctx.new_page()
                    pg.goto(url)
                    pg.wait_for_function("window.studio && window.studio.ready", timeout=60_000)
                    res["interactive"].append(pg.evaluate("window.studio.timings.interactive") / 1000)
                pg.select_option("#example", "grid16")
                for k in range(args.repeats + 1):
                    pg.click("#decode")
                    pg.wait_for_function(f"window.studio.decodes >= {k + 1} || document.getElementById('status').className === 'error'",
                                         timeout=300_000)
                    if pg.evaluate("window.studio.decodes") < k + 1:
                        raise SystemExit(f"error: decode failed: {pg.text_content('#status')}")
                    res["decode_first" if k == 0 else "decode"].append(pg.evaluate("window.studio.timings.decode") / 1000)
                    if k:
                        res["decoder_seconds"].append(pg.evaluate("window.studio.lastReport.seconds"))
                if health["model_state"] == "ready" and overlays:
                    for k in range(args.repeats):
                        name = overlays[k % len(overlays)]
                        local = Path(tmp) / name
                        local.write_bytes(httpx.get(f"{url}/api/images/{name}").content)
                        pg.evaluate("window.studio.timings.predict = null")
                        pg.set_input_files("#sketch-file", str(local))
                        pg.wait_for_function("window.studio.timings.predict || document.getElementById('status').className === 'error'",
                                             timeout=300_000)
                        t = pg.evaluate("window.studio.timings.predict")
                        if not t:
                            raise SystemExit(f"error: predict failed: {pg.text_content('#status')}")
                        res["predict"].append(t / 1000)
                if args.screenshot:
                    n = pg.evaluate("window.studio.decodes")
                    pg.click("#decode")
                    pg.wait_for_function(f"window.studio.decodes > {n} || document.getElementById('status').className === 'error'",
                                         timeout=300_000)
                    save_screenshot(pg, args.screenshot)
                browser.close()
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    load_after = os.getloadavg()
    print(f"studio benchmark, model {health['model']} ({health['model_state']}), {os.cpu_count()} CPUs, "
          f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after")
    print("| what | measured | target |\n|---|---|---|")
    print(f"| page interactive | {summary(res['interactive'])} | < 2 s |")
    print(f"| 16-node decode round trip (request to surface shown) | {summary(res['decode'])}; first of the session {summary(res['decode_first'])} | <= 1.5 s |")
    over = [a - b for a, b in zip(res["decode"], res["decoder_seconds"])]
    print(f"| of which the decoder itself (report seconds) | {summary(res['decoder_seconds'])}; the rest (HTTP, pool, files, GLB load, drawing) {summary(over)} | |")
    print(f"| predict round trip (upload to skeleton drawn) | {summary(res['predict'])} | <= 2 s |")
    if args.json:
        args.json.write_text(json.dumps({"health": health, "load": [load_before, load_after], **res}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
