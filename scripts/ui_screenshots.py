"""Screenshots of the Prefect and MLflow UIs after a tiny run of the whole pipeline, in a browser.

What a user sees after the README's quick run, checked in headless Chromium rather than assumed:

1. the working tree is copied (as git lists it) into a temporary folder, so nothing here touches
   the checkout's data, store or params;
2. ``scripts/prefect_local.sh up`` and ``run --param params_overlay=tests/orchestration/params.tiny.yaml``
   run there (a Prefect server on 127.0.0.1, the deployment, a worker), which trains and evaluates
   the tiny rows and fills that copy's MLflow store; the run's wall time is printed;
3. ``mlflow server`` starts on 127.0.0.1 on that store;
4. Chromium (``--chromium``, /usr/bin/chromium by default, driven by Playwright) opens the pages
   below and saves one PNG each into ``--out``; a page that does not show what it must (the runs
   table, the run names, the graph, the artifacts) fails the script with one line naming it.

Every server it starts is stopped by its process group, also on failure. Run from the repository
root with the project's environment (about 3-10 minutes on two cores)::

    source scripts/env.sh
    python scripts/ui_screenshots.py --out out/ui-screenshots

Playwright for Python drives the system's Chromium (``pip install playwright``; its own browser
download is not needed). Pages saved:

- ``prefect-dashboard.png``, ``prefect-deployment.png``: the dashboard (no promotions) and the
  ``train-eval/default`` deployment, whose description says what makes it ready;
- ``prefect-flow-run-graph.png``: the flow run's graph, DVC's DAG as task dependencies;
- ``prefect-artifact-summary.png``: the ``pipeline-summary`` artifact of that run;
- ``mlflow-eval-experiment.png``, ``mlflow-train-experiment.png``: the runs tables of both
  experiments (runs named ``v4.2 / evaluate``; ``v4.2 / train`` holding ``v4.2 / stage1`` and
  ``v4.2 / stage2``);
- ``mlflow-train-run-metrics.png``: a training stage's loss curves (by step);
- ``mlflow-eval-run-sheet.png``: an evaluation run's comparison sheet among its artifacts.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TINY = "tests/orchestration/params.tiny.yaml"


class CheckFailed(RuntimeError):
    """A page did not show what it must."""


def copy_tree(dst: Path) -> Path:
    """The working tree as git lists it (tracked and untracked-not-ignored files) and .dvc/ config."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        if (ROOT / rel).is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dst / rel)
    shutil.copytree(ROOT / ".dvc", dst / ".dvc", ignore=shutil.ignore_patterns("cache", "tmp", "config.local"),
                    dirs_exist_ok=True)
    subprocess.run([sys.executable, "-m", "dvc", "config", "--local", "core.no_scm", "true"], cwd=dst, check=True)
    return dst


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get_json(url: str, body: dict[str, Any] | None = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or "null")


@contextmanager
def mlflow_server(store: Path, log: Path) -> Iterator[str]:
    """``mlflow server`` on 127.0.0.1 and a free port over ``store`` (sqlite); yields its address."""
    port = free_port()
    with open(log, "w") as out:
        proc = subprocess.Popen([str(BIN / "mlflow"), "server", "--backend-store-uri", f"sqlite:///{store}",
                                 "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            if proc.poll() is not None:
                raise CheckFailed(f"mlflow server exited {proc.returncode}; see {log}")
            try:
                urllib.request.urlopen(url + "/health", timeout=2)
                break
            except OSError:
                time.sleep(0.5)
        else:
            raise CheckFailed(f"mlflow server did not answer within 300 s; see {log}")
        yield url
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


def shoot(page: Any, url: str, path: Path, must_show: list[str], what: str, settle_ms: int = 1500,
          click: str | None = None) -> None:
    """Open ``url`` (and click the tab or button named ``click``), wait until every text of
    ``must_show`` is on the page, save a screenshot."""
    page.goto(url, wait_until="domcontentloaded")
    if click:
        try:
            page.get_by_text(click, exact=True).first.click(timeout=60_000)
        except Exception as e:  # noqa: BLE001 - Playwright's TimeoutError
            page.screenshot(path=str(path))
            raise CheckFailed(f"{what}: no {click!r} to click at {url} (screenshot {path})") from e
    for text in must_show:
        try:
            page.get_by_text(text, exact=False).first.wait_for(state="visible", timeout=60_000)
        except Exception as e:  # noqa: BLE001 - Playwright's TimeoutError; the screenshot says why
            page.screenshot(path=str(path), full_page=False)
            raise CheckFailed(f"{what}: {text!r} not shown at {url} (screenshot {path})") from e
    page.wait_for_timeout(settle_ms)  # charts and the graph draw after their data arrives
    page.screenshot(path=str(path), full_page=False)
    print(f"saved {path}")


def prefect_pages(page: Any, api: str, out: Path, flow_run: str) -> None:
    """The pages of the UI that the server's address opens (Prefect 3.9's V2 UI, under /v2)."""
    root = api.removesuffix("/api")
    shoot(page, root + "/", out / "prefect-dashboard.png", ["Dashboard"], "Prefect dashboard", settle_ms=3000)
    if "/v2" not in page.url:
        raise CheckFailed(f"{root}/ opened {page.url}, not the V2 UI that the docs describe")
    for text in ("Upgrade", "Join the Prefect Community", "Prefect Cloud", "will be removed"):
        if page.get_by_text(text, exact=False).count():
            raise CheckFailed(f"the Prefect dashboard shows promotional content {text!r} ({out / 'prefect-dashboard.png'})")
    ui = root + "/v2"
    dep = get_json(f"{api}/deployments/filter", {"deployments": {"name": {"any_": ["default"]}}})[0]
    # The UI shows the deployment "Not Ready" while no worker polls its pool; its description says which to start.
    shoot(page, f"{ui}/deployments/deployment/{dep['id']}", out / "prefect-deployment.png", ["prefect worker start"],
          "Prefect deployment", click="Description")
    # The graph is drawn on a canvas: its labels are no text to wait for, the tabs under it are.
    shoot(page, f"{ui}/runs/flow-run/{flow_run}", out / "prefect-flow-run-graph.png", ["Task Runs", "Completed"],
          "Prefect flow run", settle_ms=6000)
    art = get_json(f"{api}/artifacts/filter", {"artifacts": {"flow_run_id": {"any_": [flow_run]},
                                                             "key": {"any_": ["pipeline-summary"]}}})[0]
    shoot(page, f"{ui}/artifacts/artifact/{art['id']}", out / "prefect-artifact-summary.png", ["Pipeline run"],
          "Prefect artifact")


def mlflow_pages(page: Any, url: str, store: Path, out: Path) -> None:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{store}")
    ev = client.get_experiment_by_name("s2ms-eval")
    tr = client.get_experiment_by_name("s2ms-train")
    if ev is None or tr is None:
        raise CheckFailed(f"the store {store} has no s2ms-eval / s2ms-train experiment: the tiny run logged nothing")
    shoot(page, f"{url}/#/experiments/{ev.experiment_id}/runs", out / "mlflow-eval-experiment.png",
          ["v4.2 / evaluate", "classical / baseline"], "MLflow evaluation experiment")
    # The GenAI / Model training switch at the top left is the browser's choice (GenAI until
    # changed): the pages below are shown as after choosing "Model training".
    ml = "?workflowType=machine_learning"
    shoot(page, f"{url}/#/experiments/{tr.experiment_id}/runs{ml}", out / "mlflow-train-experiment.png",
          ["v4.2 / train"], "MLflow training experiment")
    # The runs table folds child runs under their parent: unfold the two-stage training.
    cell = page.locator("[role=gridcell]", has_text="v4.2 / train")
    cell.locator("button[data-component-id*='runnamecellrenderer']").first.click()
    try:
        page.get_by_text("v4.2 / stage2").first.wait_for(timeout=30_000)
    except Exception as e:  # noqa: BLE001 - Playwright's TimeoutError
        page.screenshot(path=str(out / "mlflow-train-experiment.png"))
        raise CheckFailed("MLflow training experiment: v4.2 / train does not unfold into its stage runs") from e
    page.wait_for_timeout(1000)
    page.screenshot(path=str(out / "mlflow-train-experiment.png"))
    (single,) = client.search_runs([tr.experiment_id], "attributes.run_name = 'v3.2 / single'")
    shoot(page, f"{url}/#/experiments/{tr.experiment_id}/runs/{single.info.run_id}/model-metrics{ml}",
          out / "mlflow-train-run-metrics.png", ["loss"], "MLflow training run", settle_ms=500)
    page.get_by_placeholder("Search metric charts").fill("loss")
    page.wait_for_timeout(4000)
    page.screenshot(path=str(out / "mlflow-train-run-metrics.png"))
    (row,) = client.search_runs([ev.experiment_id], "tags.`s2ms.row` = 'v4_2'")
    sheets = [a.path for a in client.list_artifacts(row.info.run_id, "sheets")]
    if not sheets:
        raise CheckFailed(f"evaluation run {row.info.run_id} of v4.2 has no comparison sheet under sheets/")
    shoot(page, f"{url}/#/experiments/{ev.experiment_id}/runs/{row.info.run_id}/artifacts/{sheets[0]}{ml}",
          out / "mlflow-eval-run-sheet.png", [Path(sheets[0]).name], "MLflow evaluation run", settle_ms=4000)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/ui-screenshots"), help="folder for the PNG files")
    ap.add_argument("--chromium", default="/usr/bin/chromium", help="the Chromium executable Playwright drives")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy (its path is printed)")
    ap.add_argument("--reuse", type=Path, default=None,
                    help="a copy kept by --keep: serve its store and server state again, without a new run")
    a = ap.parse_args(argv)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("error: playwright is not installed; pip install playwright (the system Chromium is used)", file=sys.stderr)
        return 2
    if not Path(a.chromium).is_file():
        print(f"error: no Chromium at {a.chromium}; install it (apt-get install chromium) or pass --chromium PATH",
              file=sys.stderr)
        return 2
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    tmp = a.reuse.resolve() if a.reuse else Path(tempfile.mkdtemp(prefix="s2ms-ui-"))
    repo = tmp / "repo" if a.reuse else copy_tree(tmp / "repo")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PATH=f"{BIN}{os.pathsep}{env.get('PATH', '')}", PREFECT_HOME=str(tmp / "prefect"),
               S2MS_PREFECT_PORT=str(free_port()))
    api = f"http://127.0.0.1:{env['S2MS_PREFECT_PORT']}/api"
    local = ["bash", "scripts/prefect_local.sh"]
    try:
        subprocess.run(local + ["up"], cwd=repo, env=env, check=True)
        if a.reuse:
            flow_run = get_json(f"{api}/flow_runs/filter", {"sort": "START_TIME_DESC", "limit": 1})[0]["id"]
        else:
            t0 = time.monotonic()
            res = subprocess.run(local + ["run", "--param", f"params_overlay={TINY}"], cwd=repo, env=env,
                                 capture_output=True, text=True)
            took = time.monotonic() - t0
            (out / "quick-run.log").write_text(res.stdout + res.stderr)
            if res.returncode != 0:
                raise CheckFailed(f"the quick run failed (exit {res.returncode}); its output is in {out / 'quick-run.log'}")
            print(f"quick run (scripts/prefect_local.sh run with {TINY}): {took:.0f} s")
            flow_run = next(ln.split()[2].rstrip(":") for ln in res.stdout.splitlines() if ln.startswith("flow run "))
        store = repo / "mlruns" / "mlflow.db"
        with sync_playwright() as pw, mlflow_server(store, tmp / "mlflow.log") as mlflow_url:
            browser = pw.chromium.launch(executable_path=a.chromium, headless=True)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            prefect_pages(page, api, out, flow_run)
            mlflow_pages(page, mlflow_url, store, out)
            browser.close()
    except (CheckFailed, subprocess.CalledProcessError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        subprocess.run(local + ["down"], cwd=repo, env=env)
        if a.keep or a.reuse:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
