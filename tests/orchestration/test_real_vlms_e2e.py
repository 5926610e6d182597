"""Real VLM families through the pipeline, as a GPU node would run them, at tiny size on CPU.

Tiny random-weight Qwen2-VL, Qwen2.5-VL, Qwen3-VL and LLaVA folders, built with the families'
own transformers classes, processors and chat templates and saved as the hub ships them
(``sketch2minsurf/models/random_hub.py``), are named by ``base_models.<key>.path`` in a temporary copy of
the repository; ``dvc repro`` then runs ``train@`` (LoRA with the S2MS loss, two stages) and
``evaluate@`` (batched, grammar-constrained generation, parsing and scoring) for each, logging
to MLflow. The stock Qwen processors need torchvision for their video side; without it (this
CPU machine) the loader reads the same files with the stock class minus its video slot, so the
whole run still goes through; what does need torchvision (``AutoProcessor`` on a Qwen folder)
is tested in ``tests/training/test_hub_folders.py`` and skipped there with that reason.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest
import yaml

from .conftest import ROOT, TINY_PARAMS, base_env, copy_repo, run

sys.path.insert(0, str(ROOT / "tests" / "training"))

from sketch2minsurf.models.random_hub import FAMILIES, build  # noqa: E402
from tiny_fixtures import make_tiny_dataset  # noqa: E402


def real_overlay(tmp_path: Path, families=FAMILIES) -> tuple[dict, dict[str, Path]]:
    """The tiny profile with one ``path:`` base model, a two-stage training and a row per family."""
    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.prompts import get_prompt
    from sketch2minsurf.training.data import load_records

    ds, _ = make_tiny_dataset(tmp_path / "tok_data")
    texts = [r.target for r in load_records(ds / "train.jsonl")] + [get_prompt("TextDetailed")]
    folders = {f: build(f, train_tokenizer(texts, 320), tmp_path / "hub" / f) for f in families}
    over = yaml.safe_load((ROOT / TINY_PARAMS).read_text())
    over["base_models"] = {f"hub_{f}": {"path": str(p)} for f, p in folders.items()}
    over["train_rows"] = {f"hub_{f}": {"base_model": f"hub_{f}", "version": "v4", "recipe": "two_stage",
                                       "stage1": {"beta": 0.5, "steps": 1}, "stage2": {"beta": 1.6, "steps": 1}} for f in families}
    over["rows"] = {f"hub_{f}": {"name": f"hub {f}", "label": f"{f} from a hub-shaped folder", "training": f"hub_{f}", "version": "v4",
                                 "temperature": 1.0, "top_p": 0.95, "tables": ["architecture"], "arch": f} for f in families}
    over["evaluate"] = {**over.get("evaluate", {}), "max_images": 2, "batch_size": 2, "max_new_tokens": 64}
    return over, folders


@pytest.mark.slow
def test_hub_shaped_real_families_train_and_evaluate_through_dvc(tmp_path: Path):
    from flows.dag import apply_params_overlay

    repo = copy_repo(tmp_path / "repo")
    over, folders = real_overlay(tmp_path)
    (repo / "params.real.yaml").write_text(yaml.safe_dump(over, sort_keys=False))
    apply_params_overlay(repo, "params.real.yaml")
    targets = [f"{stage}@hub_{f}" for f in FAMILIES for stage in ("train", "evaluate")]
    t0 = time.monotonic()
    run([sys.executable, "-m", "dvc", "repro", *targets], cwd=repo, env=base_env(), timeout=5400)
    print(f"dvc repro of {len(targets)} stages and their upstream: {time.monotonic() - t0:.0f} s")
    params = yaml.safe_load((repo / "params.yaml").read_text())
    import mlflow

    def client(uri: str):
        return mlflow.MlflowClient(tracking_uri=uri.replace("sqlite:///", f"sqlite:///{repo}/", 1))

    train_client = client(params["train"]["tracking"]["uri"])
    eval_client = client(params["evaluate"]["tracking"]["uri"])
    eval_exp = eval_client.get_experiment_by_name(params["evaluate"]["tracking"]["experiment"])
    eval_runs = {r.data.tags["s2ms.row"]: r for r in eval_client.search_runs([eval_exp.experiment_id])}
    for f in FAMILIES:
        key = f"hub_{f}"
        link = json.loads((repo / "data" / "models" / key / "s2ms_link.json").read_text())
        assert Path(link["path"]) == folders[f].resolve() and link["model_type"] == f
        train = json.loads((repo / "data" / "train" / key / "train.json").read_text())
        assert train["recipe"] == "two_stage" and set(train["runs"]) == {"stage1", "stage2"}
        assert [train["stages"][s]["beta"] for s in ("stage1", "stage2")] == [0.5, 1.6]
        for stage, run_id in train["runs"].items():
            r = train_client.get_run(run_id)
            assert r.info.status == "FINISHED" and r.data.params["beta"] in ("0.5", "1.6"), (key, stage)
        adapter = repo / "data" / "train" / key / "stage2" / "adapter"
        assert (adapter / "adapter_model.safetensors").is_file()
        stock = json.loads((folders[f] / "processor_config.json").read_text())["processor_class"]
        assert json.loads((adapter / "processor_config.json").read_text())["processor_class"] == stock
        metrics = json.loads((repo / "data" / "eval" / key / "metrics.json").read_text())
        preds = [json.loads(x) for x in (repo / "data" / "eval" / key / "predictions.jsonl").read_text().splitlines() if x.strip()]
        # Two images of each test set (the five and the held-out ones), one sample each, scored against the truth.
        sets = len(params["evaluate"]["test_sets"]) + len(params["evaluate"].get("held_out") or [])
        assert sets == 6 and len(preds) == sets * 2, (key, len(preds))
        assert metrics and eval_runs[key].info.status == "FINISHED", key


def nightly_overlay(folder: Path) -> dict:
    """params.gpu.yaml with its base model's `path:` on ``folder`` and the tiny sizes: what the
    `reevaluate/gpu-nightly` deployment merges, shrunk to a CPU (float32, one thread)."""
    from flows.dag import merge_params

    gpu = yaml.safe_load((ROOT / "params.gpu.yaml").read_text())
    tiny = yaml.safe_load((ROOT / TINY_PARAMS).read_text())
    over = merge_params(gpu, {k: v for k, v in tiny.items() if k not in ("base_models", "train_rows", "rows", "replace_sections")})
    over["base_models"] = {"vlm": {"path": str(folder)}}
    over["train_rows"] = {"v3_2": {"base_model": "vlm", "version": "v4", "recipe": "single", "single": {"steps": 1}},
                          "v4_2": {"base_model": "vlm", "version": "v4", "recipe": "two_stage", "stage1": {"beta": 0.5, "steps": 1},
                                   "stage2": {"beta": 1.6, "steps": 1}}}
    over["rows"] = tiny["rows"]
    over["replace_sections"] = ["base_models", "train_rows", "rows", "baselines"]
    over["train"]["lora"] = gpu["train"]["lora"]  # the profile's adapter (rank 64, all linear layers), not the tiny one
    over["train"].update(dtype="float32", gradient_checkpointing=False, num_threads=1, batch_size=2, grad_accum=1, save_steps=2)
    over["evaluate"].update(max_images=2, samples=1, batch_size=2, max_new_tokens=64, num_threads=1)
    return over


@pytest.mark.slow
def test_gpu_nightly_deployment_reevaluates_on_a_path_base_model(repo_copy: Path, tmp_path: Path, prefect_env: dict[str, str]):
    """`reevaluate/gpu-nightly` from prefect.yaml, on the GPU profile whose base model is a
    hub-shaped folder given by `path:`, at tiny size: the deployment a GPU node would run."""
    import subprocess

    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.prompts import get_prompt
    from sketch2minsurf.training.data import load_records

    from .conftest import BIN, api, stop

    repo, env = repo_copy, prefect_env
    ds, _ = make_tiny_dataset(tmp_path / "tok_data")
    texts = [r.target for r in load_records(ds / "train.jsonl")] + [get_prompt("TextDetailed")]
    folder = build("qwen2_vl", train_tokenizer(texts, 320), tmp_path / "hub" / "qwen2_vl")
    (repo / "params.nightly.yaml").write_text(yaml.safe_dump(nightly_overlay(folder), sort_keys=False))
    spec = yaml.safe_load((repo / "prefect.yaml").read_text())
    pool = next(d for d in spec["deployments"] if d["name"] == "gpu-nightly")["work_pool"]["name"]
    prefect = str(BIN / "prefect")
    run([prefect, "work-pool", "create", pool, "--type", "process"], cwd=repo, env=env)
    run([prefect, "--no-prompt", "deploy", "--name", "gpu-nightly"], cwd=repo, env=env)
    out = run([prefect, "deployment", "run", "reevaluate/gpu-nightly", "--param", "params_overlay=params.nightly.yaml",
               "--param", 'rows=["v4.2"]'], cwd=repo, env=env)
    import re

    run_id = re.search(r"UUID: ([0-9a-f-]{36})", out).group(1)
    log = tmp_path / "worker.log"
    with open(log, "w") as f:
        worker = subprocess.Popen([prefect, "worker", "start", "--pool", pool, "--run-once"], cwd=repo, env=env,
                                  stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        worker.wait(timeout=2400)
    except subprocess.TimeoutExpired:
        pytest.fail(f"worker still running after 2400 s:\n{log.read_text()[-4000:]}")
    finally:
        stop(worker)
    fr = api(env["PREFECT_API_URL"], f"/flow_runs/{run_id}")
    assert fr["state_type"] == "COMPLETED", log.read_text()[-4000:]
    params = yaml.safe_load((repo / "params.yaml").read_text())
    assert params["base_models"] == {"vlm": {"path": str(folder)}} and params["train"]["lora"]["rank"] == 64
    link = json.loads((repo / "data" / "models" / "vlm" / "s2ms_link.json").read_text())
    assert Path(link["path"]) == folder.resolve()
    train = json.loads((repo / "data" / "train" / "v4_2" / "train.json").read_text())
    assert train["base_model"] == "data/models/vlm" and set(train["runs"]) == {"stage1", "stage2"}
    assert json.loads((repo / "data" / "eval" / "v4_2" / "metrics.json").read_text())
    assert (repo / "reports" / "ablation.md").is_file()
