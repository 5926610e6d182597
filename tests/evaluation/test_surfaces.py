"""Decoding a row's predictions: counts by skeleton, rates, failures, the sheet and the MLflow run.

The predictions are written by hand in the contract's format (docs/evaluation-contract.md): a
square ring (genus 1, closed), the same ring with its nodes in another order (a duplicate), a
tube (genus 0, two open ends), a cross of two pipes cutting through each other (the decoder
refuses it, the stage's repair separates the pipes) and a parse failure, over two test sets of a tiny dataset folder with real PNGs, and
a real MLflow run in a temporary SQLite store.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sketch2minsurf.description import describe
from sketch2minsurf.skeleton import Skeleton
from sketch2minsurf.subjects import content_hash


def _sk(points, size, edges) -> Skeleton:
    return Skeleton.from_dict({
        "nodes": [{"x": x, "y": y, "z": z, "size": size} for x, y, z in points],
        "edges": [{"source": a, "target": b, "type": "solid"} for a, b in edges],
    })


RING = _sk([(-0.5, 0.5, 0.0), (0.5, 0.5, 0.0), (0.5, -0.5, 0.0), (-0.5, -0.5, 0.0)], 0.12,
           [(0, 1), (1, 2), (2, 3), (3, 0)])
RING_PERMUTED = RING.permuted([2, 0, 3, 1])
TUBE = _sk([(-0.5, 0.0, 0.0), (0.5, 0.0, 0.0)], 0.12, [(0, 1)])
# Two pipes crossing at the origin with no node there: they cut through each other.
CROSS = _sk([(-0.6, 0.0, 0.0), (0.6, 0.0, 0.0), (0.0, -0.6, 0.0), (0.0, 0.6, 0.0)], 0.1, [(0, 1), (2, 3)])

FAST = {"max_skeletons": None, "sheet_count": 4, "decoder": {}}


def _line(test_set: str, rid: str, sk: Skeleton | None, status: str = "ok", reason: str | None = None,
          score: float = 0.5) -> dict:
    metrics = {k: (score if status == "ok" else 0.0) for k in
               ("score", "connect_acc", "position_acc", "topology_similarity", "node_num_acc", "nodesize_acc",
                "se_connect_acc", "ve_connect_acc")}
    return {"row": "r1", "test_set": test_set, "id": rid, "sample": 0, "text": None, "status": status, "reason": reason,
            "frame": "camera", "skeleton": sk.to_dict() if sk is not None else None, "metrics": metrics}


def _dataset(root: Path) -> Path:
    from PIL import Image, ImageDraw

    ds = root / "dataset"
    (ds / "img").mkdir(parents=True)
    (ds / "card.json").write_text(json.dumps({"version": "v4"}))
    for test_set, truths in (("line", [RING, TUBE, RING]), ("sketch", [RING, CROSS, TUBE])):
        recs = []
        for k, truth in enumerate(truths):
            im = Image.new("L", (64, 64), 255)
            ImageDraw.Draw(im).ellipse((10 + k, 10, 50, 50), outline=0, width=3)
            name = f"img/{test_set}-{k}.png"
            im.save(ds / name)
            recs.append({"messages": [{"role": "user", "content": "<image>skeleton?"},
                                      {"role": "assistant", "content": describe(truth, "v4")}],
                         "images": [name], "id": f"test-{k:05d}"})
        (ds / f"test_{test_set}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return ds


def _eval_dir(root: Path, run_id: str | None, uri: str | None) -> Path:
    ev = root / "eval" / "r1"
    ev.mkdir(parents=True)
    lines = [
        _line("line", "test-00000", RING, score=0.9),
        _line("line", "test-00001", None, "parse_failed", "no JSON object in the text"),
        _line("line", "test-00002", RING_PERMUTED),
        _line("sketch", "test-00000", RING),
        _line("sketch", "test-00001", CROSS, score=0.7),
        _line("sketch", "test-00002", TUBE),
    ]
    (ev / "predictions.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    run = {"row": "r1", "name": "r 1.0", "experiment": "s2ms-eval", "images_per_set": 3, "samples": 1}
    if run_id:
        run.update(mlflow_run_id=run_id, tracking_uri=uri)
    (ev / "run.json").write_text(json.dumps(run))
    return ev


@pytest.fixture(scope="module")
def decoded(tmp_path_factory):
    """One decode of the hand-made row, logged to a real MLflow run."""
    import mlflow

    from sketch2minsurf.evaluation.surfaces import decode_row

    root = tmp_path_factory.mktemp("surfaces")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    client = mlflow.tracking.MlflowClient(uri)
    exp = client.create_experiment("s2ms-eval", artifact_location=(root / "artifacts").as_uri())
    run_id = client.create_run(exp, run_name="r 1.0", tags={"s2ms.row": "r1", "s2ms.kind": "evaluation"}).info.run_id
    client.set_terminated(run_id, "FINISHED")
    ds = _dataset(root)
    ev = _eval_dir(root, run_id, uri)
    out = root / "surfaces" / "r1"
    summary = decode_row(ev, out, FAST, dataset_dir=ds, row="r1", progress=False)
    return {"summary": summary, "out": out, "client": client, "run_id": run_id, "root": root, "ds": ds}


def _surfaces(out: Path) -> dict[str, dict]:
    return {d["hash"]: d for d in map(json.loads, (out / "surfaces.jsonl").read_text().splitlines())}


def test_duplicates_are_decoded_once_and_counted_by_count(decoded):
    assert content_hash(RING) == content_hash(RING_PERMUTED)
    lines = _surfaces(decoded["out"])
    assert set(lines) == {content_hash(RING), content_hash(TUBE), content_hash(CROSS)}
    assert lines[content_hash(RING)]["count"] == 3
    assert lines[content_hash(TUBE)]["count"] == 1
    assert lines[content_hash(CROSS)]["count"] == 1


def test_surfaces_match_the_decoders_checks(decoded):
    import trimesh

    from sketch2minsurf.decoder.checks import topology

    lines = _surfaces(decoded["out"])
    ring, tube, cross = (lines[content_hash(s)] for s in (RING, TUBE, CROSS))
    assert ring["error"] is None and ring["edge_manifold"] and ring["watertight"]
    assert (ring["genus"], ring["boundary_loops"]) == (1, 0)
    assert tube["error"] is None and tube["edge_manifold"] and tube["watertight"]
    assert (tube["genus"], tube["boundary_loops"]) == (0, 2)
    # the cross is refused as predicted; repaired (its pipes moved apart) it decodes
    assert cross["error"] is None and cross["edge_manifold"] and cross["watertight"]
    assert cross["repaired"] and {a["action"] for a in cross["repair"]} == {"separate_pipes"}
    assert cross["repair"][0]["nodes"] == [0, 1, 2, 3] and cross["repair"][0]["detail"]
    assert ring["repaired"] is False and ring["repair"] == [] and tube["repair"] == []
    assert all(d["seconds"] >= 0 for d in lines.values())
    # The ring's surface kept for the sheet is the open surface the decoder checked.
    mesh = trimesh.load(decoded["out"] / "meshes" / f"{content_hash(RING)}.ply", process=False)
    top = topology(mesh)
    assert (top["genus"], top["boundary_loops"], top["nonmanifold_edges"]) == (1, 0, 0)


def test_summary_rates_over_parsed_predictions(decoded):
    s = json.loads((decoded["out"] / "summary.json").read_text())
    assert s["manifold_rate"] == decoded["summary"]["manifold_rate"]  # the file is what the function returned
    assert (s["predictions"], s["parsed"], s["distinct"], s["decoded"]) == (6, 5, 3, 3)
    # ring x3 and tube decode as predicted, the cross once repaired: 5 of 5 parsed predictions.
    assert s["manifold_rate"] == pytest.approx(1.0)
    assert s["watertight_rate"] == pytest.approx(1.0)
    assert s["decode_failure_rate"] == 0.0
    assert (s["repaired"], s["repaired_share"]) == (1, pytest.approx(1 / 5))
    assert s["settings"]["repair"] is True
    assert s["test_sets"]["line"]["parsed"] == 2 and s["test_sets"]["line"]["manifold_rate"] == 1.0
    assert s["test_sets"]["sketch"]["decode_failure_rate"] == 0.0
    assert s["settings"]["decoder"]["max_iterations"] == 15  # the fast settings are recorded


def test_sheet_is_an_image_and_logged_to_the_run(decoded):
    from PIL import Image

    sheet = decoded["out"] / "sheet.png"
    with Image.open(sheet) as im:
        im.verify()
    with Image.open(sheet) as im:
        assert im.format == "PNG" and im.height > im.width  # four rows of four panels
        pixels = np.asarray(im.convert("L"))
    assert pixels.std() > 10  # something was drawn
    run = decoded["client"].get_run(decoded["run_id"])
    assert run.data.metrics["manifold_rate"] == pytest.approx(1.0)
    assert run.data.metrics["decode_failure_rate"] == pytest.approx(0.0)
    assert "watertight_rate" in run.data.metrics
    arts = [a.path for a in decoded["client"].list_artifacts(decoded["run_id"], "sheets")]
    assert arts == ["sheets/sheet.png"]


def test_run_json_without_id_only_warns_and_bad_keys_are_refused(decoded, tmp_path, capsys):
    from sketch2minsurf.evaluation.surfaces import decode_row

    ev = _eval_dir(tmp_path, None, None)
    # keep it quick: only the first distinct skeleton, no sheet rows
    s = decode_row(ev, tmp_path / "out", {"max_skeletons": 1, "sheet_count": 0}, progress=False)
    assert "names no MLflow run" in capsys.readouterr().err
    assert (s["distinct"], s["attempted"], s["rated"]) == (3, 1, 3)  # the ring, predicted 3 times
    assert s["manifold_rate"] == 1.0
    with pytest.raises(ValueError, match="decode_predictions.decoder: unknown key.*max_iterations"):
        decode_row(ev, tmp_path / "out2", {"decoder": {"max_iteration": 3}}, progress=False)
    with pytest.raises(ValueError, match="unknown key.*sheet_count"):
        decode_row(ev, tmp_path / "out2", {"sheets": 3}, progress=False)


def test_a_cap_takes_the_test_sets_in_turn(tmp_path):
    """max_skeletons below the distinct count: the first skeleton of every test set before the
    second of any, so the decoded sample is not the first test set in the file."""
    from sketch2minsurf.evaluation.surfaces import decode_row
    from sketch2minsurf.subjects import content_hash

    ev = tmp_path / "eval" / "r1"
    ev.mkdir(parents=True)
    lines = [_line("line", "test-00000", TUBE), _line("line", "test-00001", CROSS), _line("line", "test-00002", CROSS),
             _line("sketch", "test-00000", RING), _line("sketch", "test-00001", TUBE)]
    (ev / "predictions.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    (ev / "run.json").write_text(json.dumps({"row": "r1", "name": "r 1.0", "experiment": "s2ms-eval"}))
    s = decode_row(ev, tmp_path / "out", {"max_skeletons": 2, "sheet_count": 0, "decoder": {"max_iterations": 3}},
                   progress=False, log_mlflow=False)
    got = [json.loads(x)["hash"] for x in (tmp_path / "out" / "surfaces.jsonl").read_text().splitlines()]
    assert got == [content_hash(TUBE), content_hash(RING)]
    assert (s["distinct"], s["attempted"], s["rated"]) == (3, 2, 3)  # the tube twice, the ring once


def test_two_decoder_workers_write_what_one_process_writes(tmp_path):
    from sketch2minsurf.evaluation.surfaces import decode_row

    ev = _eval_dir(tmp_path, None, None)
    got = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        s = decode_row(ev, out, {"max_skeletons": None, "sheet_count": 3, "workers": workers,
                                 "decoder": {"max_iterations": 3}}, progress=False, log_mlflow=False)
        lines = [json.loads(x) for x in (out / "surfaces.jsonl").read_text().splitlines()]
        meshes = {f.name: f.read_bytes() for f in sorted((out / "meshes").iterdir())}
        got[workers] = ([{k: v for k, v in d.items() if k != "seconds"} for d in lines], meshes,
                        {k: v for k, v in s.items() if k in ("manifold_rate", "watertight_rate", "attempted", "decoded")})
    assert got[1] == got[2] and len(got[1][0]) == 3 and got[1][1]


def test_bad_decoder_workers_is_a_one_line_error():
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams

    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(ValueError, match=r"decode_predictions.workers = .*an integer >= 1"):
            DecodePredictionsParams.from_dict({"workers": bad})


def test_cli_missing_eval_exits_2_with_the_fix(tmp_path, capsys):
    from tasks.decode_predictions import main

    params = tmp_path / "params.yaml"
    params.write_text("rows: {v1_0: {}}\ndecode_predictions: {max_skeletons: null, sheet_count: 8, decoder: {}}\n")
    rc = main(["--params", str(params), "--row", "v1_0", "--eval", str(tmp_path / "nothing"),
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "dvc repro evaluate@v1_0" in err[0]
    assert not (tmp_path / "out").exists()


def test_predictions_without_sizes_are_filled_or_fail(tmp_path):
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams, decode_skeleton

    bare = RING.with_sizes(None)
    filled, _ = decode_skeleton(bare, DecodePredictionsParams())
    assert filled["sizes"] == "filled" and filled["error"] is None and filled["genus"] == 1
    refused, mesh = decode_skeleton(bare, DecodePredictionsParams(missing_size=None))
    assert mesh is None and refused["error"] and "size" in refused["error"]


def test_a_prediction_at_one_point_is_refused_for_its_coincident_nodes_not_its_sizes():
    """A v1 prediction (no sizes) with every node at one point: the sizes cannot be filled in from
    an edge length of 0, and the refusal names the coincident nodes, the first real cause."""
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams, decode_skeleton

    point = _sk([(0.2, 0.3, 0.0)] * 6, 0.1, [(i, i + 1) for i in range(5)]).with_sizes(None)
    res, mesh = decode_skeleton(point, DecodePredictionsParams(repair=False))
    assert mesh is None and res["sizes"] == "predicted"
    assert res["error"].startswith("nodes 0 and 1 coincide (5 of 5 edges have length 0"), res["error"]
    assert "no size;" not in res["error"]
    # half the edges of length 0 is a median of 0 too
    half = _sk([(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.5, 0.0, 0.0)], 0.1, [(0, 1), (2, 3), (1, 2)])
    res, _ = decode_skeleton(half.with_sizes(None), DecodePredictionsParams(repair=False))
    assert res["error"].startswith("nodes 0 and 1 coincide (2 of 3 edges have length 0"), res["error"]
    # with repair on, the sizes are filled from a fallback length and the nodes spread apart
    res, _ = decode_skeleton(point, DecodePredictionsParams())
    assert [a["action"] for a in res["repair"]][:2] == ["fill_sizes", "spread_nodes"]


def test_repair_off_refuses_as_predicted_and_scores_stay_unrepaired(decoded, tmp_path):
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams, decode_skeleton

    refused, mesh = decode_skeleton(CROSS, DecodePredictionsParams(repair=False))
    assert mesh is None and "cut through each other" in refused["error"] and "repair" not in refused
    fixed, mesh = decode_skeleton(CROSS, DecodePredictionsParams())
    assert mesh is not None and fixed["repaired"] and fixed["error"] is None
    # The stage never rescores: the row's predictions (their skeletons and scores) are untouched
    # and the sheet's score is the one the evaluation computed on the unrepaired prediction.
    lines = [json.loads(t) for t in (decoded["root"] / "eval" / "r1" / "predictions.jsonl").read_text().splitlines()]
    cross_line = next(d for d in lines if d["skeleton"] and content_hash(Skeleton.from_dict(d["skeleton"])) == content_hash(CROSS))
    assert Skeleton.from_dict(cross_line["skeleton"]) == CROSS and cross_line["metrics"]["score"] == 0.7


def test_cli_decodes_a_row_and_refuses_another_rows_eval(tmp_path, capsys):
    from tasks.decode_predictions import main

    ds, ev = _dataset(tmp_path), _eval_dir(tmp_path, None, None)
    params = tmp_path / "params.yaml"
    params.write_text("rows: {r1: {}, r2: {}}\ndecode_predictions: {max_skeletons: 2, sheet_count: 2, decoder: {}}\n")
    out = tmp_path / "out"
    args = ["--params", str(params), "--eval", str(ev), "--dataset", str(ds), "--out", str(out)]
    assert main(args + ["--row", "r1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["distinct"], summary["attempted"]) == (3, 2)
    assert (out / "sheet.png").stat().st_size > 0
    assert len((out / "surfaces.jsonl").read_text().splitlines()) == 2
    capsys.readouterr()
    assert main(args + ["--row", "r2"]) == 2
    assert "evaluation of row 'r1', not 'r2'" in capsys.readouterr().err


def test_sheet_titles_mark_repaired_surfaces():
    from sketch2minsurf.evaluation.sheets import _OK, _REPAIRED, _surface_title

    res = {"edge_manifold": True, "watertight": True, "genus": 0, "boundary_loops": 4, "error": None,
           "repaired": True, "repair": [{"action": "separate_pipes", "nodes": [0, 1, 2, 3], "detail": "moved"}]}
    text, color = _surface_title(res, "ok")
    assert "REPAIRED (1 changes: separate_pipes)" in text and color == _REPAIRED
    text, color = _surface_title({**res, "repaired": False, "repair": []}, "ok")
    assert "REPAIRED" not in text and color == _OK


def test_a_thin_node_widens_the_fast_grid_instead_of_the_full_retry():
    """One node far thinner than the rest: at the fast settings' 96-cell cap a grid cell would be
    more than twice its radius, which the decoder refuses. The fast try's grid then follows the
    radius rule up to the defaults' cap (160 cells) and keeps its short relaxation; no retry at
    the defaults, and the line records the cap."""
    from sketch2minsurf.decoder import DecodeError, decode
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams, decode_skeleton

    thin = Skeleton.from_dict({
        "nodes": [{"x": -1.0, "y": 0.0, "z": 0.0, "size": 0.1}, {"x": 0.0, "y": 0.0, "z": 0.0, "size": 0.1},
                  {"x": 1.0, "y": 0.0, "z": 0.0, "size": 0.009}],
        "edges": [{"source": 0, "target": 1, "type": "solid"}, {"source": 1, "target": 2, "type": "solid"}],
    })
    params = DecodePredictionsParams(repair=False)
    with pytest.raises(DecodeError) as e:  # the fast settings as they are refuse it
        decode(thin, config=params.decode_config())
    assert e.value.rule == "grid", str(e.value)
    res, mesh = decode_skeleton(thin, params)
    assert res["error"] is None and res["edge_manifold"] and res["watertight"], res
    assert res["max_resolution"] == 160 and "retried" not in res
    assert mesh is not None
    # a skeleton the fast grid resolves keeps the fast cap and records none
    res, _ = decode_skeleton(TUBE, params)
    assert "max_resolution" not in res and "retried" not in res
