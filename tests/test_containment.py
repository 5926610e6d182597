"""Paths that come from data stay where they belong: dataset and index image paths resolve inside
the renders folder, and the surfaces stage removes only the mesh files it wrote."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sketch2minsurf.skeleton import Skeleton
from sketch2minsurf.training.data import load_records


def _sk() -> Skeleton:
    return Skeleton([(0, 0, 0), (0, 0, 0.5)], [0.2, 0.2], [(0, 1)], ["solid"])


def test_dataset_record_image_outside_the_renders_folder_is_refused(tmp_path):
    renders, ds = tmp_path / "renders", tmp_path / "datasets" / "v4"
    (renders / "images").mkdir(parents=True)
    ds.mkdir(parents=True)
    (renders / "images" / "a.png").write_bytes(b"png")
    (tmp_path / "secret.png").write_bytes(b"not yours")
    rec = {"messages": [{"role": "user", "content": "<image>Describe."}, {"role": "assistant", "content": "{}"}],
           "id": "a"}
    good = dict(rec, images=["../../renders/images/a.png"])
    bad = dict(rec, images=["../../secret.png"])
    (ds / "train.jsonl").write_text(json.dumps(good) + "\n" + json.dumps(bad) + "\n")
    assert len(load_records(ds / "train.jsonl")) == 2  # no root given: the caller's business
    with pytest.raises(ValueError, match=r"train.jsonl:2: image '../../secret.png' is outside the renders folder") as e:
        load_records(ds / "train.jsonl", images_root=renders)
    assert "\n" not in str(e.value)
    (ds / "train.jsonl").write_text(json.dumps(good) + "\n")
    assert len(load_records(ds / "train.jsonl", images_root=renders)) == 1


def test_renders_index_image_outside_the_folder_is_refused(tmp_path):
    from tasks.dataset import SheetParams, VersionParams, make_dataset

    renders = tmp_path / "renders"
    renders.mkdir()
    entry = {"id": "train-0", "split": "train", "family": "f", "n_nodes": 2, "skeleton": _sk().to_dict(),
             "images": {"line": "../outside.png"}}
    (renders / "index.jsonl").write_text(json.dumps(entry) + "\n")
    with pytest.raises(ValueError, match=r"'train-0' image '../outside.png' is outside"):
        make_dataset("v4", VersionParams.from_dict("v4", {"prompt": "TextDetailed", "images": ["line"]}),
                     SheetParams(), renders, tmp_path / "ds")


def test_sheet_meshes_remove_only_their_own_files(tmp_path):
    import trimesh

    from sketch2minsurf.evaluation.surfaces import _write_meshes

    folder = tmp_path / "meshes"
    folder.mkdir()
    for name in ("0123456789abcdef.ply", "x0123456789abcde.ply", "keep.ply", "ABCDEF0123456789.ply"):
        (folder / name).write_text("old")
    box = trimesh.creation.box()
    _write_meshes(folder, {"fedcba9876543210": box})
    assert sorted(p.name for p in folder.iterdir()) == ["ABCDEF0123456789.ply", "fedcba9876543210.ply", "keep.ply"]
