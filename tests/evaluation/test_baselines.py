"""The baselines on hand-drawn images whose answers are known, and the baseline stage end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketch2minsurf.baselines import structure_key
from sketch2minsurf.evaluation.evaluate import classical_predictor, prior_predictor
from sketch2minsurf.frames import to_relative
from sketch2minsurf.scoring import score_sample
from sketch2minsurf.training.data import load_ground_truth, load_records
from tasks import baseline as stage

from .conftest import bar_skeleton, drawn_dataset, ring_skeleton, write_params


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    """Test images: a ring and a bar; training skeletons: three rings (two sizes) and one bar."""
    train = [ring_skeleton(0.5), ring_skeleton(0.45), ring_skeleton(0.55, size=0.08), bar_skeleton()]
    return drawn_dataset(tmp_path_factory.mktemp("drawn"), [ring_skeleton(), bar_skeleton()], train)


def test_classical_reads_a_drawn_ring_and_bar(drawn):
    ds, renders = drawn
    recs = load_records(ds / "test_line.jsonl", load_ground_truth(renders))
    predict = classical_predictor("v4")
    for rec, nodes, edges in zip(recs, (4, 2), (4, 1)):
        pr = predict(rec)
        assert pr.ok and pr.frame == "camera"
        assert (pr.skeleton.n_nodes, pr.skeleton.n_edges) == (nodes, edges)
        assert np.allclose(pr.skeleton.positions[:, 2], 0.0)  # a drawing shows no depth
        m = score_sample(pr, rec.gt).metrics
        assert m["node_num_acc"] == 1.0 and m["se_connect_acc"] == 1.0 and m["score"] > 0.8
        assert np.allclose(np.sort(pr.skeleton.sizes), np.sort(rec.gt.sizes), atol=0.02)  # tube radii from the distance transform


def test_classical_in_a_relative_frame_version_is_moved_like_a_model_answer(drawn):
    ds, renders = drawn
    rec = load_records(ds / "test_line.jsonl", load_ground_truth(renders))[1]
    camera, relative = classical_predictor("v4")(rec), classical_predictor("v1")(rec)
    assert relative.frame == "relative"
    assert np.allclose(relative.skeleton.positions, to_relative(camera.skeleton).positions)
    assert score_sample(relative, rec.gt).metrics["position_acc"] == pytest.approx(score_sample(camera, rec.gt).metrics["position_acc"], abs=0.01)


def test_prior_answers_the_most_common_training_skeleton(drawn):
    ds, renders = drawn
    gt = load_ground_truth(renders)
    train = [r.gt for r in load_records(ds / "train.jsonl", gt)]
    recs = load_records(ds / "test_line.jsonl", gt)
    predict = prior_predictor("v4", train)
    answers = [predict(r) for r in recs]
    assert all(a.skeleton is answers[0].skeleton for a in answers)  # the same answer for every image
    assert structure_key(answers[0].skeleton) == structure_key(ring_skeleton())
    assert any(answers[0].skeleton == s for s in train[:3])  # one of the rings, unchanged
    assert score_sample(answers[0], recs[0].gt).metrics["node_num_acc"] == 1.0
    assert score_sample(answers[0], recs[1].gt).metrics["score"] == 0.0  # a ring for a bar: wrong node count
    rel = prior_predictor("v2", train)(recs[0])
    assert rel.frame == "relative" and np.allclose(rel.skeleton.positions, to_relative(answers[0].skeleton).positions)


def _run(params, key, drawn, out):
    ds, renders = drawn
    return stage.main(["--params", str(params), "--baseline", key, "--dataset", str(ds), "--renders", str(renders),
                       "--out", str(out)])


@pytest.mark.slow
def test_baseline_stage_scores_decodes_and_logs(drawn, store, tmp_path, capsys):
    from mlflow.entities import ViewType
    from mlflow.tracking import MlflowClient

    params = write_params(tmp_path / "params.yaml", store, "eval-baselines", test_sets=["line"])
    for key in ("prior", "classical"):
        assert _run(params, key, drawn, tmp_path / key) == 0, capsys.readouterr().err
        out = tmp_path / key
        lines = [json.loads(s) for s in (out / "predictions.jsonl").read_text().splitlines()]
        assert len(lines) == 2 and all(d["text"] is None and d["status"] == "ok" and d["sample"] == 0 for d in lines)
        m = json.loads((out / "metrics.json").read_text())
        assert m["overall"]["parse_failure_rate"] == 0.0 and m["overall"]["score_std"] == pytest.approx(0.0)
        assert "score_sample_std" not in m["overall"]
        # Surfaces of the predictions, with decode_predictions' function.
        summary = json.loads((out / "surfaces" / "summary.json").read_text())
        assert summary["parsed"] == 2 and summary["distinct"] == (1 if key == "prior" else 2)
        assert (out / "surfaces" / "surfaces.jsonl").is_file() and (out / "surfaces" / "sheet.png").is_file()
        run = json.loads((out / "run.json").read_text())
        r = MlflowClient(f"sqlite:///{store}/mlflow.db").get_run(run["mlflow_run_id"])
        assert {k: r.data.tags[k] for k in ("s2ms.method", "s2ms.recipe", "s2ms.row", "s2ms.order", "s2ms.kind")} == {
            "s2ms.method": key, "s2ms.recipe": "none", "s2ms.row": key, "s2ms.kind": "evaluation",
            "s2ms.order": "901" if key == "prior" else "900"}
        assert r.data.metrics["score"] == pytest.approx(m["overall"]["score"]) and "manifold_rate" in r.data.metrics
    classical = json.loads((tmp_path / "classical" / "metrics.json").read_text())
    prior = json.loads((tmp_path / "prior" / "metrics.json").read_text())
    assert classical["test_sets"]["line"]["node_num_acc"] == 1.0  # a ring and a bar, read right
    assert prior["test_sets"]["line"]["node_num_acc"] == 0.5  # the ring, for both images
    assert classical["overall"]["score"] > prior["overall"]["score"]
    # one active run per key
    c = MlflowClient(f"sqlite:///{store}/mlflow.db")
    exp = c.get_experiment_by_name("eval-baselines")
    assert len(c.search_runs([exp.experiment_id], run_view_type=ViewType.ACTIVE_ONLY)) == 2


def test_bad_baseline_exits_2_with_one_line(drawn, store, tmp_path, capsys):
    import yaml

    params = write_params(tmp_path / "params.yaml", store)
    assert _run(params, "learned", drawn, tmp_path / "o") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: no baselines.learned") and "classical, prior" in err and "\n" not in err
    data = yaml.safe_load(params.read_text())
    data["baselines"]["prior"]["method"] = "oracle"
    data["decode_predictions"] = {"sheet_count": -1}
    params.write_text(yaml.safe_dump(data))
    assert _run(params, "prior", drawn, tmp_path / "o") == 2
    assert "sheet_count" in capsys.readouterr().err
    data["decode_predictions"] = {}
    params.write_text(yaml.safe_dump(data))
    assert _run(params, "prior", drawn, tmp_path / "o") == 2
    err = capsys.readouterr().err
    assert "baselines.prior.method: 'oracle'" in err and "classical, prior" in err
    assert not (tmp_path / "o").exists()
