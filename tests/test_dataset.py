"""Dataset stages end to end on tiny sizes: records, test sets, parsing back, and DVC."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sketch2minsurf.description import VERSIONS, parse
from sketch2minsurf.frames import reading_order, to_frame
from sketch2minsurf.skeleton import Skeleton
from tasks.dataset import TREATMENTS, SheetParams, VersionParams, make_dataset
from tasks.renders import RendersParams, make_renders
from tasks.subjects import SubjectsParams, make_subjects

ROOT = Path(__file__).resolve().parents[1]

TINY = {"n_train": 4, "n_val": 2, "n_test": 3}


def tiny_params() -> dict:
    """The project's params.yaml with the counts shrunk; everything else as shipped."""
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["subjects"].update(TINY)
    p["renders"].update(workers=1)
    p["dataset"]["common"].update(sheet_count=4, sheet_columns=2, sheet_thumb=150)
    return p


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    p = tiny_params()
    make_subjects(SubjectsParams.from_dict(p["subjects"]), root / "subjects", progress=False)
    make_renders(RendersParams.from_dict(p["renders"]), root / "subjects", root / "renders", progress=False)
    sheet = SheetParams.from_dict(p["dataset"]["common"])
    for v, vp in p["dataset"]["versions"].items():
        make_dataset(v, VersionParams.from_dict(v, vp), sheet, root / "renders", root / "datasets" / v)
    return root


def _records(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def _files(ds: Path) -> list[Path]:
    return [ds / "train.jsonl", ds / "val.jsonl"] + [ds / f"test_{t}.jsonl" for t in TREATMENTS]


def test_counts_and_dataset_info(built):
    for v in VERSIONS:
        ds = built / "datasets" / v
        assert len(_records(ds / "train.jsonl")) == TINY["n_train"]
        assert len(_records(ds / "val.jsonl")) == TINY["n_val"]
        info = json.loads((ds / "dataset_info.json").read_text())
        assert set(info) == {f"s2ms_{v}_{n}" for n in ["train", "val"] + [f"test_{t}" for t in TREATMENTS]}
        for entry in info.values():
            assert entry["formatting"] == "sharegpt" and (ds / entry["file_name"]).is_file()
            assert entry["columns"] == {"messages": "messages", "images": "images"}
        card = json.loads((ds / "card.json").read_text())
        assert card["counts"]["train"] == TINY["n_train"] and card["render_failures"] == 0
        assert sum(card["train_node_counts"].values()) == TINY["n_train"]
        assert (ds / "contact_sheet.png").stat().st_size > 0


def test_image_tags_match_images_and_resolve(built):
    for v in VERSIONS:
        ds = built / "datasets" / v
        for f in _files(ds):
            for r in _records(f):
                user, assistant = r["messages"]
                assert user["role"] == "user" and assistant["role"] == "assistant"
                assert user["content"].count("<image>") == len(r["images"]) >= 1
                for im in r["images"]:
                    assert (ds / im).is_file()  # relative to the dataset folder, as LLaMA-Factory reads it
    v3 = _records(built / "datasets" / "v3" / "train.jsonl")
    assert all(len(r["images"]) == 2 for r in v3)


def test_descriptions_parse_back_to_their_subjects_in_reading_order(built):
    index = {e["id"]: e for e in _records(built / "renders" / "index.jsonl")}
    for v, spec in VERSIONS.items():
        for f in _files(built / "datasets" / v):
            for r in _records(f):
                res = parse(r["messages"][1]["content"], v)
                assert res.status == "ok", res.reason
                truth = to_frame(Skeleton.from_dict(index[r["id"]]["skeleton"]), spec.frame)
                truth = truth.permuted(reading_order(truth.positions))
                got = res.skeleton
                assert np.array_equal(got.adjacency, truth.adjacency)
                assert np.abs(got.positions - truth.positions).max() <= 0.005 + 1e-9
                if spec.sizes:
                    assert np.abs(got.sizes - truth.sizes).max() <= 0.005 + 1e-9


def test_test_sets_share_subjects_disjoint_from_training(built):
    index = {e["id"]: e for e in _records(built / "renders" / "index.jsonl")}
    ids = None
    for v in VERSIONS:
        ds = built / "datasets" / v
        for t in TREATMENTS:
            got = [r["id"] for r in _records(ds / f"test_{t}.jsonl")]
            assert ids is None or got == ids
            ids = got
        assert len(ids) == TINY["n_test"]
        train_hashes = {index[r["id"]]["hash"] for r in _records(ds / "train.jsonl") + _records(ds / "val.jsonl")}
        assert not train_hashes & {index[i]["hash"] for i in ids}
    # Each test set shows its own treatment of the subject.
    r0 = {t: _records(built / "datasets" / "v4" / f"test_{t}.jsonl")[0]["images"] for t in TREATMENTS}
    assert all(r0[t][0].endswith(f"_{t}.png") for t in TREATMENTS)


def test_dataset_stage_is_deterministic(built):
    p = tiny_params()["dataset"]
    v = "v3"
    # A sibling folder, so the image paths (relative to the dataset folder) come out the same.
    again = built / "datasets_again" / v
    make_dataset(v, VersionParams.from_dict(v, p["versions"][v]), SheetParams.from_dict(p["common"]),
                 built / "renders", again)
    for f in sorted((built / "datasets" / v).iterdir()):
        assert (again / f.name).read_bytes() == f.read_bytes(), f.name


def test_dataset_stage_writes_the_held_out_set_in_the_tiny_profile(built, tmp_path):
    """The dataset stage's command on params.yaml with the tests' tiny profile merged in: one
    test_<set>.jsonl per dataset.common.test_sets, the held-out freehand set among them, on the
    same subjects as the other test sets, in RGB, and never in a training record."""
    from PIL import Image

    from flows.dag import merge_params
    from tasks.dataset import main

    profile = yaml.safe_load((ROOT / "tests" / "orchestration" / "params.tiny.yaml").read_text())
    merged = merge_params(yaml.safe_load((ROOT / "params.yaml").read_text()), profile)
    # The fixture's renders are the profile's data stages (the same counts).
    assert {k: merged["subjects"][k] for k in TINY} == TINY
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(merged, sort_keys=False))
    out = tmp_path / "v4"
    assert main(["--version", "v4", "--params", str(tmp_path / "params.yaml"), "--renders", str(built / "renders"),
                 "--out", str(out)]) == 0
    assert "freehand" in merged["dataset"]["common"]["test_sets"]
    for t in merged["dataset"]["common"]["test_sets"]:
        assert (out / f"test_{t}.jsonl").is_file(), t
    held = _records(out / "test_freehand.jsonl")
    assert [r["id"] for r in held] == [r["id"] for r in _records(out / "test_line.jsonl")]
    assert len(held) == TINY["n_test"]
    for r in held:
        assert r["images"][0].endswith("_freehand.png")
        with Image.open(out / r["images"][0]) as im:
            assert im.mode == "RGB" and im.size == (750, 750)
    assert "s2ms_v4_test_freehand" in json.loads((out / "dataset_info.json").read_text())
    for split in ("train", "val"):
        assert not any("freehand" in im for r in _records(out / f"{split}.jsonl") for im in r["images"])


def test_v3_pairs_each_image_with_its_shading(built):
    for f in _files(built / "datasets" / "v3"):
        for r in _records(f):
            assert r["images"][1].endswith("_shaded.png")


def test_bad_version_params_name_the_fix():
    with pytest.raises(ValueError, match="allowed: TextSimple"):
        VersionParams.from_dict("v1", {"prompt": "TextFancy", "images": ["line"]})
    with pytest.raises(ValueError, match="needs 'prompt' and 'images'"):
        VersionParams.from_dict("v1", {"prompt": "TextSimple"})
    with pytest.raises(ValueError, match="allowed: line, shaded"):
        RendersParams.from_dict({"modes": {"train": ["pastel"]}})


def test_rendered_nodes_lie_on_the_surface(built):
    from PIL import Image

    from test_render import nodes_on_surface

    for e in _records(built / "renders" / "index.jsonl"):
        shaded = np.asarray(Image.open(built / "renders" / e["images"]["shaded"]))
        assert nodes_on_surface(Skeleton.from_dict(e["skeleton"]), shaded).all(), e["id"]


def test_renders_index_is_a_manifest_of_the_images(built):
    # Downstream stages depend on index.jsonl alone, so it must change whenever an image does.
    import hashlib

    images = sorted((built / "renders" / "images").rglob("*.png"))
    listed = {}
    for e in _records(built / "renders" / "index.jsonl"):
        assert e["sha256"].keys() == e["images"].keys(), e["id"]
        listed.update({e["images"][m]: e["sha256"][m] for m in e["images"]})
    assert sorted(listed) == sorted(p.relative_to(built / "renders").as_posix() for p in images)
    for rel, digest in listed.items():
        assert hashlib.sha256((built / "renders" / rel).read_bytes()).hexdigest() == digest, rel


def test_renders_are_deterministic(built, tmp_path):
    p = tiny_params()
    p["renders"]["modes"] = {"train": [], "val": [], "test": ["line", "sketch", "scan"]}
    make_renders(RendersParams.from_dict(p["renders"]), built / "subjects", tmp_path / "r", progress=False)
    for e in _records(tmp_path / "r" / "index.jsonl"):
        for mode, rel in e["images"].items():
            assert (tmp_path / "r" / rel).read_bytes() == (built / "renders" / rel).read_bytes(), (e["id"], mode)


def test_failures_past_threshold_fail_the_stage(built, tmp_path):
    # A subject too large for the camera's depth range cannot render: it must be reported.
    src = tmp_path / "subjects"
    shutil.copytree(built / "subjects", src)
    lines = (src / "test.jsonl").read_text().splitlines()
    bad = json.loads(lines[0])
    bad["skeleton"]["nodes"][0]["size"] = 0.0
    (src / "test.jsonl").write_text("\n".join([json.dumps(bad)] + lines[1:]) + "\n")
    p = tiny_params()["renders"]
    p["modes"] = {"train": [], "val": [], "test": ["line"]}
    with pytest.raises(RuntimeError, match="1 of 3 test subjects failed"):
        make_renders(RendersParams.from_dict(p), src, tmp_path / "r", progress=False)
    fails = _records(tmp_path / "r" / "failures.jsonl")
    assert [f["seed"] for f in fails] == [bad["seed"]] and "size" in fails[0]["error"]


@pytest.mark.slow
def test_dvc_repro_tiny_then_noop(tmp_path):
    """`dvc repro` of the data stages in a temp copy, a no-op rerun, and per-version prompts."""
    work = tmp_path / "repo"
    work.mkdir()
    shutil.copy(ROOT / ".dvcignore", work / ".dvcignore")
    # Only the data stages: the project's dvc.yaml also trains models, which is not this test's job.
    pipeline = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    pipeline["stages"] = {k: v for k, v in pipeline["stages"].items() if k in ("subjects", "renders", "dataset")}
    (work / "dvc.yaml").write_text(yaml.safe_dump(pipeline, sort_keys=False))
    for d in ("tasks", "sketch2minsurf"):
        shutil.copytree(ROOT / d, work / d, ignore=shutil.ignore_patterns("__pycache__"))
    p = tiny_params()
    p["renders"]["workers"] = 2
    (work / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    dvc = [sys.executable, "-m", "dvc"]

    def run(*args: str) -> str:
        res = subprocess.run([*dvc, *args], cwd=work, env=env, capture_output=True, text=True)
        assert res.returncode == 0, res.stdout + res.stderr
        return res.stdout + res.stderr

    run("init", "--no-scm", "-q")
    run("config", "core.analytics", "false")
    out = run("repro")
    for stage in ("subjects", "renders", "dataset@v1", "dataset@v4"):
        assert f"Running stage '{stage}'" in out
    assert len(_records(work / "data" / "datasets" / "v2" / "test_scan.jsonl")) == TINY["n_test"]
    assert len(_records(work / "data" / "datasets" / "v4" / "test_freehand.jsonl")) == TINY["n_test"]
    again = run("repro")
    assert "Running stage" not in again
    # Rewording TextSimple (v1's prompt) leaves v2, v3 and v4 up to date.
    prompts = work / "sketch2minsurf" / "prompts.py"
    prompts.write_text(prompts.read_text().replace("Look at this picture", "Look at this image"))
    status = run("status")
    assert "dataset@v1" in status
    assert not any(f"dataset@{v}" in status for v in ("v2", "v3", "v4"))
    assert "renders" not in status and "subjects:" not in status


def test_card_names_the_treatments_and_the_sheet_has_a_readable_legend(built):
    from PIL import Image

    from tasks.dataset import sheet_font_px

    for v in VERSIONS:
        ds = built / "datasets" / v
        card_md = (ds / "card.md").read_text()
        card = json.loads((ds / "card.json").read_text())
        assert "{treatment}" not in card_md and "{treatment}" not in json.dumps(card)
        assert list(card["test_images"]) == list(TREATMENTS)
        assert card["test_images"]["scan"][0] == "scan"
        assert "scan: scan" in card_md and "sketch_overlay: sketch_overlay" in card_md
    assert json.loads((built / "datasets" / "v3" / "card.json").read_text())["test_images"]["line"] == ["line", "shaded"]
    # labels of the shipped sheet size (300 px tiles) and of the tiny one are >= 14 px
    assert sheet_font_px(300) >= 14 and sheet_font_px(150) >= 14
    with Image.open(built / "datasets" / "v1" / "contact_sheet.png") as im:
        # 2 x 2 tiles of 150 px, each with a label band under it, below a header with the legend
        assert im.width == 300 and im.height > 2 * 150 + 2 * sheet_font_px(150)


def _llamafactory_python() -> Path | None:
    """The Python of an environment with LLaMA-Factory: $S2MS_LLAMAFACTORY_PYTHON, or .lf-venv
    (scripts/llamafactory_env.sh builds it; LLaMA-Factory pins transformers <= 5.6)."""
    env = os.environ.get("S2MS_LLAMAFACTORY_PYTHON")
    py = Path(env) if env else ROOT / ".lf-venv" / "bin" / "python"
    return py if py.exists() else None


@pytest.mark.slow
@pytest.mark.skipif(_llamafactory_python() is None, reason="no LLaMA-Factory environment: it pins transformers <= 5.6, "
                    "so it lives in .lf-venv (scripts/llamafactory_env.sh) or at $S2MS_LLAMAFACTORY_PYTHON; the "
                    "records are still checked against its documented ShareGPT format above")
def test_llamafactory_reads_every_version_with_its_own_converter(built):
    """LLaMA-Factory's dataset_info parser, reader and ShareGPT converter on every version:
    every entry, every record, every image resolved with media_dir the version folder."""
    folders = [built / "datasets" / v for v in VERSIONS]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([str(_llamafactory_python()), str(ROOT / "scripts" / "llamafactory_check.py"), *map(str, folders)],
                         cwd=built, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(res.stdout.strip().splitlines()[-1])["folders"]
    for v, folder in zip(VERSIONS, folders):
        got = report[str(folder.resolve())]
        want = {f: _records(folder / f"{f}.jsonl") for f in ["train", "val"] + [f"test_{t}" for t in TREATMENTS]}
        assert got["entries"] == len(want) == len(json.loads((folder / "dataset_info.json").read_text()))
        assert got["records"] == sum(map(len, want.values()))
        assert got["images"] == sum(len(r["images"]) for rs in want.values() for r in rs)
    assert report[str(folders[2].resolve())]["images"] > report[str(folders[2].resolve())]["records"]  # v3: two per record
    # Bad input is named: a record whose image is gone fails the check with the entry and record.
    bad = built / "datasets" / "bad_v1"  # beside the others, so the relative image paths resolve
    shutil.copytree(folders[0], bad)
    recs = _records(bad / "train.jsonl")
    recs[0]["images"] = ["missing.png"]
    (bad / "train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    res = subprocess.run([str(_llamafactory_python()), str(ROOT / "scripts" / "llamafactory_check.py"), str(bad)],
                         cwd=built, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode != 0 and "missing.png did not resolve" in res.stderr, res.stderr[-2000:]
