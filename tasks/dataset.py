"""DVC stage ``dataset@vN``: the ShareGPT records of one version, its test sets and a card.

``make_dataset(version, params, renders_dir, out_dir)`` reads the renders index and writes,
under ``out_dir``:

- ``train.jsonl``, ``val.jsonl``: one record per subject,
  ``{"messages": [{"role": "user", "content": "<image>...PROMPT"}, {"role": "assistant",
  "content": DESCRIPTION}], "images": [...], "id": ...}``, one ``<image>`` tag per image;
- ``test_<treatment>.jsonl`` for each test treatment of ``dataset.common.test_sets`` (by default
  the five test sets ``line``, ``overlay``, ``sketch``, ``sketch_overlay``, ``scan`` and the
  held-out drawing style ``freehand``), all on the same test subjects;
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
from typing import Any, Mapping, Sequence


from sketch2minsurf.description import VERSIONS, describe
from sketch2minsurf.frames import reading_order
from sketch2minsurf.prompts import get_prompt
from sketch2minsurf.io import atomic_write, atomic_write_text
from sketch2minsurf.skeleton import SOLID, Skeleton
from sketch2minsurf.settings import reject_unknown_keys
from tasks._cli import run_stage

#: The test treatments when params name none: the five test sets, then the held-out style.
TREATMENTS = ("line", "overlay", "sketch", "sketch_overlay", "scan", "freehand")
#: Render modes a training record may never show: the held-out drawing style.
HELD_OUT = ("freehand",)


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
        held = [m for m in p.images if m in HELD_OUT]
        if held:
            raise ValueError(f"params dataset.versions.{version}.images: {', '.join(held)} is the held-out drawing style, "
                             "never trained on; it is a test treatment (dataset.common.test_sets)")
        return p


@dataclass(frozen=True)
class SheetParams:
    """``params.yaml`` section ``dataset.common``: the contact sheet's size and the test treatments
    every version writes a ``test_<set>.jsonl`` for."""

    sheet_count: int = 16
    sheet_columns: int = 4
    sheet_thumb: int = 300
    test_sets: tuple[str, ...] = field(default=TREATMENTS, metadata={"help": "render modes of the test files, in order"})

    def __post_init__(self) -> None:
        v = self.test_sets
        if isinstance(v, str) or not isinstance(v, (list, tuple)) or not v or \
                any(not isinstance(m, str) or not m for m in v) or len(set(v)) != len(v):
            raise ValueError(f"params dataset.common.test_sets = {v!r}: give a list of distinct render modes, "
                             f"e.g. [{', '.join(TREATMENTS)}]")
        object.__setattr__(self, "test_sets", tuple(v))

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
    # Nodes in reading order, so that a model never has to guess which node comes first.
    sk = sk.permuted(reading_order(sk.positions))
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


#: Colours of the contact sheet's skeleton: solid edges, virtual edges, node size rings.
SHEET_SOLID, SHEET_VIRTUAL, SHEET_NODE = (220, 30, 30), (30, 80, 230), (0, 150, 0)


def sheet_font_px(thumb: int) -> int:
    """Label size of a contact sheet with ``thumb``-pixel tiles: never under 16 px (readable at a glance)."""
    return max(16, thumb // 16)


def _wrap_px(draw, text: str, font, width: int) -> list[str]:
    """``text`` in lines no wider than ``width`` pixels in ``font``."""
    lines: list[str] = []
    for word in text.split():
        if lines and draw.textlength(f"{lines[-1]} {word}", font=font) <= width:
            lines[-1] += f" {word}"
        else:
            lines.append(word)
    return lines or [""]


def _sheet_header(width: int, version: str, mode: str, font) -> "Image.Image":
    """The sheet's title, what is drawn over the images, and the colour legend."""
    from PIL import Image, ImageDraw

    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    pad, line_h = 8, int(font.size * 1.3)
    text = (f"Dataset {version}: training images ({mode}) with the target skeleton drawn over them, "
            f"in the camera frame. A ring off the surface means the frame and the image disagree.")
    lines = _wrap_px(probe, text, font, width - 2 * pad)
    legend = [("solid edge", SHEET_SOLID, "line"), ("virtual edge", SHEET_VIRTUAL, "line"), ("node size", SHEET_NODE, "ring")]
    # legend entries flow onto as many rows as the width needs
    rows: list[list[tuple[str, tuple[int, int, int], str]]] = [[]]
    x = pad
    for entry in legend:
        w = 34 + probe.textlength(entry[0], font=font) + 18
        if rows[-1] and x + w > width - pad:
            rows.append([])
            x = pad
        rows[-1].append(entry)
        x += w
    img = Image.new("RGB", (width, pad * 2 + line_h * (len(lines) + len(rows))), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    y = pad
    for line in lines:
        draw.text((pad, y), line, fill=(0, 0, 0), font=font)
        y += line_h
    for row in rows:
        x = pad
        for label, color, kind in row:
            cy = y + line_h // 2
            if kind == "line":
                draw.line([(x, cy), (x + 26, cy)], fill=color, width=4)
            else:
                draw.ellipse([x + 5, cy - 8, x + 21, cy + 8], outline=color, width=3)
            draw.text((x + 34, y), label, fill=(0, 0, 0), font=font)
            x += 34 + probe.textlength(label, font=font) + 18
        y += line_h
    return img


def contact_sheet(entries: list[dict[str, Any]], mode: str, renders: Path, sheet: SheetParams, version: str = ""):
    """A grid of ``mode`` images with each camera-frame skeleton drawn over it (PIL image, RGB).

    Solid edges are red, virtual edges blue, nodes are green rings of their size: if a ring is off
    the surface in this picture, the frame and the image disagree. A header says so, with the
    colour legend; each tile's label (id, family, node count) is drawn at the tile's own scale,
    at least 16 px high, in a band under it.
    """
    from PIL import Image, ImageDraw, ImageFont

    from sketch2minsurf.frames import camera_to_pixel

    n = min(sheet.sheet_count, len(entries))
    cols = max(1, min(sheet.sheet_columns, n))
    rows = max(1, -(-n // cols))
    t = sheet.sheet_thumb
    font = ImageFont.load_default(size=sheet_font_px(t))
    band = int(font.size * 1.5)
    header = _sheet_header(cols * t, version, mode, font)
    img = Image.new("RGB", (cols * t, header.height + rows * (t + band)), (255, 255, 255))
    img.paste(header, (0, 0))
    draw_sheet = ImageDraw.Draw(img)
    for k, e in enumerate(entries[:n]):
        im = Image.open(_image(renders, e, mode)).convert("RGB")
        w = im.width
        scale = w / t  # lines are drawn at full size, then shrunk to the tile: keep them >= 2 px there
        draw = ImageDraw.Draw(im)
        sk = Skeleton.from_dict(e["skeleton"])
        col, row = camera_to_pixel(sk.positions[:, 0], sk.positions[:, 1], w, w)
        for (a, b), ty in zip(sk.edges.tolist(), sk.edge_types.tolist()):
            color = SHEET_SOLID if ty == SOLID else SHEET_VIRTUAL
            draw.line([(col[a], row[a]), (col[b], row[b])], fill=color, width=max(3, round(2.5 * scale)))
        for i in range(sk.n_nodes):
            r = max(4.0, sk.sizes[i] * (w - 1) / 2)
            draw.ellipse([col[i] - r, row[i] - r, col[i] + r, row[i] + r], outline=SHEET_NODE,
                         width=max(2, round(2 * scale)))
        x0, y0 = (k % cols) * t, header.height + (k // cols) * (t + band)
        img.paste(im.resize((t, t), Image.Resampling.LANCZOS), (x0, y0))
        label = f"{e['id']} {e['family']} n={sk.n_nodes}"
        while draw_sheet.textlength(label, font=font) > t - 8 and len(label) > 4:
            label = label.rstrip("…")[:-1] + "…"
        draw_sheet.text((x0 + 4, y0 + t + (band - font.size) // 2), label, fill=(0, 0, 0), font=font)
    return img


def make_dataset(
    version: str, vparams: VersionParams, sheet: SheetParams, renders_dir: str | Path, out_dir: str | Path,
    treatments: Sequence[str] | None = None, progress: bool = True,
) -> dict[str, Any]:
    """Write the version's records, one test set per treatment (by default ``sheet.test_sets``),
    dataset_info.json, contact sheet and card."""
    from sketch2minsurf.progress import progress as progress_bar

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
    treatments = tuple(sheet.test_sets if treatments is None else treatments)
    bar = progress_bar(total=2 + len(treatments) + 1, desc=f"dataset {version}", unit="file", disable=not progress)
    # 1. Train and validation records.
    for split in ("train", "val"):
        recs = [_record(e, version, prompt, vparams.images, renders, out) for e in by_split[split]]
        _jsonl(out / f"{split}.jsonl", recs)
        files[split], counts[split] = f"{split}.jsonl", len(recs)
        bar.update()
    # 2. The test sets on the same subjects, one treatment each.
    test_sets: dict[str, list[str]] = {}
    for tr in treatments:
        modes = tuple(m.replace("{treatment}", tr) for m in vparams.test_images)
        test_sets[tr] = list(modes)
        recs = [_record(e, version, prompt, modes, renders, out) for e in by_split["test"]]
        _jsonl(out / f"test_{tr}.jsonl", recs)
        files[f"test_{tr}"], counts[f"test_{tr}"] = f"test_{tr}.jsonl", len(recs)
        bar.update()
    atomic_write_text(out / "dataset_info.json", json.dumps(_dataset_info(version, files), indent=2) + "\n")
    # 3. A look at the data: contact sheet and card.
    if by_split["train"]:
        save_png_rgb(out / "contact_sheet.png", contact_sheet(by_split["train"], vparams.images[0], renders, sheet, version))
    bar.update()
    bar.close()
    spec = VERSIONS[version]
    card: dict[str, Any] = {
        "version": version,
        "prompt": vparams.prompt,
        "frame": spec.frame,
        "sizes": spec.sizes,
        "images": list(vparams.images),
        # the images of each test set's records, "{treatment}" of the params filled in
        "test_images": test_sets,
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
        f"- images per training record: {', '.join(card['images'])}",
        f"- test sets ({len(card['test_images'])} treatments of the same test subjects), images per record: "
        + "; ".join(f"{tr}: {', '.join(modes)}" for tr, modes in card["test_images"].items()),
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
        card = make_dataset(a.version, vp, sheet, a.renders, a.out)
        c, sets = card["counts"], sheet.test_sets
        return (f"made {a.out}: {c['train']} train and {c['val']} val records, {len(sets)} test sets of "
                f"{c[f'test_{sets[0]}']} records ({', '.join(sets)}), contact_sheet.png, card.md")

    return run_stage(body, out=a.out, clean_stale=True,
                     start=f"dataset {a.version}: building the {a.version} records, test sets and card from {a.renders} "
                           f"into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
