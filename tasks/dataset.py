"""DVC stage ``dataset@vN``: the ShareGPT records of one version, its five test sets and a card.

``make_dataset(version, params, renders_dir, out_dir)`` reads the renders index and writes,
under ``out_dir``:

- ``train.jsonl``, ``val.jsonl``: one record per subject,
  ``{"messages": [{"role": "user", "content": "<image>...PROMPT"}, {"role": "assistant",
  "content": DESCRIPTION}], "images": [...], "id": ...}``, one ``<image>`` tag per image;
- ``test_<treatment>.jsonl`` for the five treatments (``line``, ``overlay``, ``sketch``,
  ``sketch_overlay``, ``scan``), all on the same test subjects;
- ``dataset_info.json`` naming each file for LLaMA-Factory (``s2ms_vN_train`` and so on);
- ``contact_sheet.png`` (samples with their skeletons drawn over them) and ``card.json`` /
  ``card.md`` (counts, node-count, family and operator histograms).

Image paths are relative to ``out_dir`` (LLaMA-Factory resolves them against the dataset folder),
so the renders are stored once and shared by all four versions. The description comes from
:func:`sketch2minsurf.description.describe`, in the version's frame; the prompt is the one the
version's params name.

Run by ``dvc.yaml``::

    python -m tasks.dataset --version v1 --params params.yaml --renders data/renders --out data/datasets/v1
"""

from __future__ import annotations

import argparse
import json
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping


from sketch2minsurf.description import VERSIONS, describe
from sketch2minsurf.prompts import get_prompt
from sketch2minsurf.io import atomic_write, atomic_write_text
from sketch2minsurf.skeleton import SOLID, Skeleton
from sketch2minsurf.settings import reject_unknown_keys
from tasks._cli import run_stage

TREATMENTS = ("line", "overlay", "sketch", "sketch_overlay", "scan")


@dataclass(frozen=True)
class VersionParams:
    """``params.yaml`` section ``dataset.versions.<v>``."""

    prompt: str
    images: tuple[str, ...] = field(metadata={"help": "render modes of a training record, in order"})
    test_images: tuple[str, ...] = field(
        default=("{treatment}",),
        metadata={"help": "render modes of a test record; '{treatment}' is the test set's mode"},
    )

    @classmethod
    def from_dict(cls, version: str, d: Mapping[str, Any]) -> "VersionParams":
        reject_unknown_keys(cls, d, f"params dataset.versions.{version}: unknown key(s)")
        if "prompt" not in d or "images" not in d:
            raise ValueError(f"params dataset.versions.{version}: needs 'prompt' and 'images'")
        get_prompt(d["prompt"])  # raises with the known names
        p = cls(d["prompt"], tuple(d["images"]), tuple(d.get("test_images", ("{treatment}",))))
        if not p.images or not p.test_images:
            raise ValueError(f"params dataset.versions.{version}: 'images' and 'test_images' must not be empty")
        return p


@dataclass(frozen=True)
class SheetParams:
    """``params.yaml`` section ``dataset.common``: the contact sheet's size."""

    sheet_count: int = 16
    sheet_columns: int = 4
    sheet_thumb: int = 300

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SheetParams":
        reject_unknown_keys(cls, d, "params dataset.common: unknown key(s)")
        return cls(**d)


def _image(renders: Path, entry: dict[str, Any], mode: str) -> Path:
    """The path of an index entry's image, which must lie inside the renders folder."""
    rel = entry["images"][mode]
    path = renders / rel
    if not path.resolve().is_relative_to(renders.resolve()):
        raise ValueError(f"{renders / 'index.jsonl'}: {entry.get('id')!r} image {str(rel)[:120]!r} is outside "
                         f"{renders}; rebuild the renders (dvc repro renders)")
    return path


def _record(entry: dict[str, Any], version: str, prompt: str, modes: tuple[str, ...], renders: Path, out: Path) -> dict[str, Any]:
    missing = [m for m in modes if m not in entry["images"]]
    if missing:
        raise ValueError(
            f"{entry['id']}: no {', '.join(missing)} render; add the mode to renders.modes.{entry['split']}"
        )
    images = [os.path.relpath(_image(renders, entry, m), out) for m in modes]
    sk = Skeleton.from_dict(entry["skeleton"])
    return {
        "messages": [
            {"role": "user", "content": "<image>" * len(images) + prompt},
            {"role": "assistant", "content": describe(sk, version)},
        ],
        "images": images,
        "id": entry["id"],
    }


def _jsonl(path: Path, records: list[dict[str, Any]]) -> None:
    atomic_write_text(path, "".join(json.dumps(r, ensure_ascii=False, separators=(",", ":")) + "\n" for r in records))


def _dataset_info(version: str, files: dict[str, str]) -> dict[str, Any]:
    return {
        f"s2ms_{version}_{name}": {
            "file_name": fname,
            "formatting": "sharegpt",
            "columns": {"messages": "messages", "images": "images"},
            "tags": {"role_tag": "role", "content_tag": "content", "user_tag": "user", "assistant_tag": "assistant"},
        }
        for name, fname in files.items()
    }


def contact_sheet(entries: list[dict[str, Any]], mode: str, renders: Path, sheet: SheetParams):
    """A grid of ``mode`` images with each camera-frame skeleton drawn over it (PIL image, RGB).

    Solid edges are red, virtual edges blue, nodes are rings of their size: if a ring is off the
    surface in this picture, the frame and the image disagree.
    """
    from PIL import Image, ImageDraw

    from sketch2minsurf.frames import camera_to_pixel

    n = min(sheet.sheet_count, len(entries))
    cols = max(1, min(sheet.sheet_columns, n))
    rows = max(1, -(-n // cols))
    t = sheet.sheet_thumb
    img = Image.new("RGB", (cols * t, rows * t), (255, 255, 255))
    for k, e in enumerate(entries[:n]):
        im = Image.open(_image(renders, e, mode)).convert("RGB")
        w = im.width
        draw = ImageDraw.Draw(im)
        sk = Skeleton.from_dict(e["skeleton"])
        col, row = camera_to_pixel(sk.positions[:, 0], sk.positions[:, 1], w, w)
        for (a, b), ty in zip(sk.edges.tolist(), sk.edge_types.tolist()):
            color = (220, 30, 30) if ty == SOLID else (30, 80, 230)
            draw.line([(col[a], row[a]), (col[b], row[b])], fill=color, width=3)
        for i in range(sk.n_nodes):
            r = max(4.0, sk.sizes[i] * (w - 1) / 2)
            draw.ellipse([col[i] - r, row[i] - r, col[i] + r, row[i] + r], outline=(0, 150, 0), width=2)
        draw.text((8, 8), f"{e['id']} {e['family']} n={sk.n_nodes}", fill=(0, 0, 0))
        img.paste(im.resize((t, t), Image.Resampling.LANCZOS), ((k % cols) * t, (k // cols) * t))
    return img


def make_dataset(
    version: str, vparams: VersionParams, sheet: SheetParams, renders_dir: str | Path, out_dir: str | Path
) -> dict[str, Any]:
    """Write the version's records, test sets, dataset_info.json, contact sheet and card."""
    if version not in VERSIONS:
        raise ValueError(f"unknown version {version!r} (allowed: {', '.join(VERSIONS)})")
    renders, out = Path(renders_dir), Path(out_dir)
    index = renders / "index.jsonl"
    if not index.exists():
        raise ValueError(f"{index}: missing; run the renders stage first (dvc repro renders)")
    entries = [json.loads(line) for line in index.read_text(encoding="utf-8").splitlines() if line.strip()]
    by_split: dict[str, list[dict[str, Any]]] = {s: [] for s in ("train", "val", "test")}
    for e in entries:
        by_split[e["split"]].append(e)
    failures = renders / "failures.jsonl"
    n_failed = sum(1 for line in failures.read_text().splitlines() if line.strip()) if failures.exists() else 0
    prompt = get_prompt(vparams.prompt)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    counts: dict[str, int] = {}
    # 1. Train and validation records.
    for split in ("train", "val"):
        recs = [_record(e, version, prompt, vparams.images, renders, out) for e in by_split[split]]
        _jsonl(out / f"{split}.jsonl", recs)
        files[split], counts[split] = f"{split}.jsonl", len(recs)
    # 2. Five test sets on the same subjects, one treatment each.
    for tr in TREATMENTS:
        modes = tuple(m.replace("{treatment}", tr) for m in vparams.test_images)
        recs = [_record(e, version, prompt, modes, renders, out) for e in by_split["test"]]
        _jsonl(out / f"test_{tr}.jsonl", recs)
        files[f"test_{tr}"], counts[f"test_{tr}"] = f"test_{tr}.jsonl", len(recs)
    atomic_write_text(out / "dataset_info.json", json.dumps(_dataset_info(version, files), indent=2) + "\n")
    # 3. A look at the data: contact sheet and card.
    if by_split["train"]:
        save_png_rgb(out / "contact_sheet.png", contact_sheet(by_split["train"], vparams.images[0], renders, sheet))
    spec = VERSIONS[version]
    card: dict[str, Any] = {
        "version": version,
        "prompt": vparams.prompt,
        "frame": spec.frame,
        "sizes": spec.sizes,
        "images": list(vparams.images),
        "test_images": list(vparams.test_images),
        "counts": counts,
        "render_failures": n_failed,
    }
    for split, es in by_split.items():
        card[f"{split}_families"] = dict(sorted(Counter(e["family"] for e in es).items()))
        card[f"{split}_node_counts"] = {str(k): v for k, v in sorted(Counter(e["n_nodes"] for e in es).items())}
        ops: Counter[str] = Counter()
        for e in es:
            for ed in e["skeleton"]["edges"]:
                ops[ed.get("operator") or "solid"] += 1
        card[f"{split}_edges"] = dict(sorted(ops.items()))
    atomic_write_text(out / "card.json", json.dumps(card, indent=2) + "\n")
    atomic_write_text(out / "card.md", _card_md(card))
    return card


def save_png_rgb(path: Path, image) -> None:
    """Write a PIL image atomically (temporary file, then rename)."""
    atomic_write(path, lambda tmp: image.save(tmp, format="PNG"))


def _hist(d: Mapping[str, int]) -> str:
    return ", ".join(f"{k}: {v}" for k, v in d.items()) or "(none)"


def _card_md(card: Mapping[str, Any]) -> str:
    lines = [
        f"# Dataset {card['version']}",
        "",
        f"- prompt: {card['prompt']}; frame: {card['frame']}; sizes: {'yes' if card['sizes'] else 'no'}",
        f"- images per training record: {', '.join(card['images'])}; per test record: {', '.join(card['test_images'])}",
        f"- records: {_hist(card['counts'])}",
        f"- subjects that failed to render (left out): {card['render_failures']}",
        "",
    ]
    for split in ("train", "val", "test"):
        lines += [
            f"## {split}",
            f"- families: {_hist(card[f'{split}_families'])}",
            f"- node counts: {_hist(card[f'{split}_node_counts'])}",
            f"- edges: {_hist(card[f'{split}_edges'])}",
            "",
        ]
    return "\n".join(lines + _llamafactory_md(card))


def _llamafactory_md(card: Mapping[str, Any]) -> list[str]:
    """How to train on this folder with LLaMA-Factory (docs/models.md has the whole config)."""
    v = card["version"]
    n_images = len(card["images"])
    return [
        "## Training on it with LLaMA-Factory",
        f"- `dataset_dir` and `media_dir`: this folder (images resolve against `media_dir`, also when the entry is copied elsewhere); "
        f"`dataset: s2ms_{v}_train`",
        "- `template`: the model family's (`qwen2_vl` for Qwen2-VL and Qwen2.5-VL, `qwen3_vl`, `llava`)",
        f"- `cutoff_len`: 4096 or more ({n_images} image(s) of 729 tokens at 750 px plus the prompt; at the default 2048 "
        f"{'records are cut and training fails' if n_images > 1 else 'long prompts come close'})",
        "- `image_max_pixels`: 589824 (768 x 768, the default) keeps the 750-px renders as they are",
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    from tasks._cli import load_section

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--version", required=True, choices=sorted(VERSIONS))
    ap.add_argument("--params", required=True, help="params.yaml to read the 'dataset' section from")
    ap.add_argument("--renders", required=True, help="folder written by the renders stage")
    ap.add_argument("--out", required=True, help="output folder of this version")
    a = ap.parse_args(argv)

    def body() -> None:
        section = load_section(a.params, "dataset")
        versions = section.get("versions") or {}
        if a.version not in versions:
            raise ValueError(f"{a.params}: no dataset.versions.{a.version} section; add prompt and images for it")
        vp = VersionParams.from_dict(a.version, versions[a.version])
        sheet = SheetParams.from_dict(section.get("common") or {})
        make_dataset(a.version, vp, sheet, a.renders, a.out)

    return run_stage(body, out=a.out, clean_stale=True)


if __name__ == "__main__":
    raise SystemExit(main())
