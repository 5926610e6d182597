"""ShareGPT records and their ground truth, turned into model batches.

A record is what ``tasks/dataset.py`` writes: a user turn ``"<image>...PROMPT"`` (one tag per
image, image paths relative to the dataset folder) and an assistant turn, the description. The
ground truth for the Accuracy of the S2MS loss is the camera-frame skeleton of the renders index
(``index.jsonl``, keyed by the record's ``id``); the scorer moves it into the prediction's frame.

The collator builds, per record, ``prompt ids`` (the chat template with a generation prompt, run
through the model's processor so image tokens are expanded) followed by ``target ids`` (the
description and the end-of-turn token). Labels are ``-100`` on the prompt: the loss and the
Accuracy see the target span only. Building the two parts separately, rather than masking a
rendered conversation afterwards, keeps the span exact for any chat template.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from sketch2minsurf.skeleton import Skeleton

__all__ = ["Record", "load_records", "load_ground_truth", "S2MSDataset", "S2MSCollator", "conversation"]

IGNORE = -100


@dataclass(frozen=True)
class Record:
    id: str
    prompt: str  # user text without the <image> tags
    target: str  # the description
    images: tuple[Path, ...]  # absolute paths
    gt: Skeleton | None


def load_ground_truth(renders_dir: str | Path) -> dict[str, Skeleton]:
    """``{id: camera-frame skeleton}`` from the renders stage's ``index.jsonl``."""
    index = Path(renders_dir) / "index.jsonl"
    if not index.is_file():
        raise ValueError(f"{index}: missing; pass the renders folder the dataset was built from (dvc repro renders)")
    out = {}
    for line in index.read_text(encoding="utf-8").splitlines():
        if line.strip():
            e = json.loads(line)
            out[e["id"]] = Skeleton.from_dict(e["skeleton"])
    return out


def load_records(jsonl: str | Path, gt: dict[str, Skeleton] | None = None, limit: int | None = None,
                 images_root: str | Path | None = None) -> list[Record]:
    """Records of one dataset file; every record must have a ground truth when ``gt`` is given.

    With ``images_root`` (the renders folder) every image path must resolve inside it: a record
    cannot make a stage read (and log, or train on) a file elsewhere on the machine.
    """
    path = Path(jsonl)
    root = Path(images_root).resolve() if images_root is not None else None
    if not path.is_file():
        raise ValueError(f"{path}: missing; build the dataset first (dvc repro dataset@vN)")
    base = path.parent
    out: list[Record] = []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
        if not line.strip():
            continue
        r = json.loads(line)
        user, assistant = r["messages"][0]["content"], r["messages"][1]["content"]
        n_tags = user.count("<image>")
        if n_tags != len(r["images"]):
            raise ValueError(f"{path}:{k + 1}: {n_tags} <image> tags for {len(r['images'])} images")
        rid = r.get("id", str(k))
        if gt is not None and rid not in gt:
            raise ValueError(f"{path}:{k + 1}: no ground truth for id {rid!r} in the renders index; pass the matching renders folder")
        images = tuple((base / p).resolve() for p in r["images"])
        if root is not None:
            for p, im in zip(r["images"], images):
                if not im.is_relative_to(root):
                    raise ValueError(f"{path}:{k + 1}: image {str(p)[:120]!r} is outside the renders folder {root}; "
                                     "rebuild the dataset from that renders folder")
        out.append(Record(rid, user.replace("<image>", ""), assistant, images, gt.get(rid) if gt is not None else None))
        if limit is not None and len(out) >= limit:
            break
    return out


def select_records(records: Sequence[Record], *, prompt: str | None = None, fraction: float = 1.0,
                   seed: int = 0) -> list[Record]:
    """The records a row trains or is evaluated on: a seeded share of them, with another prompt.

    ``fraction`` keeps ``ceil(fraction * n)`` records drawn with ``seed`` (in their file order);
    ``prompt`` names a prompt of :mod:`sketch2minsurf.prompts` that replaces each record's own
    (the targets stay those of the dataset version).
    """
    import math
    from dataclasses import replace

    import numpy as np

    out = list(records)
    if fraction < 1.0:
        keep = max(1, math.ceil(fraction * len(out)))
        picked = sorted(np.random.default_rng(seed).permutation(len(out))[:keep])
        out = [out[i] for i in picked]
    if prompt is not None:
        from sketch2minsurf.prompts import get_prompt

        text = get_prompt(prompt)
        out = [replace(r, prompt=text) for r in out]
    return out


def conversation(n_images: int, prompt: str) -> list[dict[str, Any]]:
    """The user turn in the content-list form every VLM chat template reads."""
    return [{"role": "user", "content": [{"type": "image"}] * n_images + [{"type": "text", "text": prompt}]}]


class S2MSDataset:
    """A list of records; items carry the record and its index (for the image-shuffle diagnostic)."""

    def __init__(self, records: Sequence[Record]):
        self.records = list(records)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> Record:
        return self.records[i]


class S2MSCollator:
    """Records to a padded batch with labels, pixel inputs and ``s2ms_gt`` (ground-truth skeletons)."""

    def __init__(self, processor, max_length: int = 4096, image_override: dict[str, tuple[Path, ...]] | None = None,
                 cache: bool = False, image_size: int | None = None, augment=None, retarget=None):
        self.processor = processor
        self.retarget = retarget
        # ``augment`` (image -> image, e.g. :class:`~.augment.DrawingAugment`) changes each picture
        # after loading, so the processed pixels of a record are not cached with it.
        self.augment = augment
        self.tok = processor.tokenizer
        self.max_length = max_length
        self.eos = self.tok.eos_token_id
        self.pad = self.tok.pad_token_id if self.tok.pad_token_id is not None else self.eos
        self.image_override = image_override or {}
        self._prompt_cache: dict[tuple[int, str], str] = {}
        # Decoding and resizing a 750-pixel PNG costs more than the tiny model's step, and the
        # images never change within a run, so ``cache`` keeps them. With ``image_size`` (a model
        # that reads every image as that square, like the tiny ones) the cache holds each image
        # file once, resized and losslessly compressed: the processor's own resize of it is then
        # the identity, so the pixels are the same, at a few per cent of a float tensor's memory
        # and once per file rather than once per record (v1 and v2 share their line drawings).
        # Without it, the processed prompt and pixels of each record are kept; so too for a
        # processor that adds coordinate channels, which it computes before resizing.
        if getattr(processor, "coordinate_channels", False):
            image_size = None
        self.image_size = image_size
        self._image_cache: dict[Path, Any] | None = {} if cache and image_size else None
        self._enc_cache: dict[tuple, Any] | None = {} if cache and not image_size else None

    def _prompt_text(self, n_images: int, prompt: str) -> str:
        key = (n_images, prompt)
        if key not in self._prompt_cache:
            self._prompt_cache[key] = self.processor.apply_chat_template(
                conversation(n_images, prompt), tokenize=False, add_generation_prompt=True
            )
        return self._prompt_cache[key]

    def _image(self, path: Path):
        import io

        from PIL import Image

        if self._image_cache is not None and path in self._image_cache:
            return Image.open(io.BytesIO(self._image_cache[path])).convert("RGB")
        im = Image.open(path).convert("RGB")
        if self.image_size:
            resample = getattr(self.processor.image_processor, "resample", None) or Image.BICUBIC
            im = im.resize((self.image_size, self.image_size), resample)
        if self._image_cache is not None:
            # Kept as a PNG: a drawing compresses about tenfold, and a small PNG decodes in
            # well under a millisecond.
            buf = io.BytesIO()
            im.save(buf, format="PNG", compress_level=1)
            self._image_cache[path] = buf.getvalue()
        return im

    def encode(self, rec: Record) -> dict[str, Any]:
        return self._item(rec, self._pixels(rec), rec.target)

    def _pixels(self, rec: Record):
        """The processor's output for the record's prompt and pictures (augmented when ``augment``)."""
        paths = self.image_override.get(rec.id, rec.images)
        key = (tuple(paths), rec.prompt)
        cache = self._enc_cache if self.augment is None else None
        enc = cache.get(key) if cache is not None else None
        if enc is None:
            images = [self._image(Path(p)) for p in paths]
            if self.augment is not None:
                images = [self.augment(im) for im in images]
            enc = self.processor(text=[self._prompt_text(len(images), rec.prompt)], images=images, return_tensors="pt")
            if cache is not None:
                cache[key] = enc
        return enc

    def _item(self, rec: Record, enc, target_text: str) -> dict[str, Any]:
        import torch

        prompt_ids = enc["input_ids"][0]
        target = self.tok(target_text, add_special_tokens=False)["input_ids"] + [self.eos]
        room = self.max_length - len(prompt_ids)
        if room < 2:
            raise ValueError(f"record {rec.id}: the prompt with its images is {len(prompt_ids)} tokens; raise train.max_length above it")
        target = torch.tensor(target[:room], dtype=prompt_ids.dtype)
        item = {
            "input_ids": torch.cat([prompt_ids, target]),
            "labels": torch.cat([torch.full_like(prompt_ids, IGNORE), target]),
            "extra": {k: v for k, v in enc.items() if k not in ("input_ids", "attention_mask", "mm_token_type_ids", "token_type_ids")},
        }
        for k in ("mm_token_type_ids", "token_type_ids"):
            if k in enc:
                item[k] = torch.cat([enc[k][0], torch.zeros_like(target)])
        return item

    def __call__(self, records: Sequence[Record], retarget=None) -> dict[str, Any]:
        """With ``retarget`` (``(records, processor outputs) -> target texts``; by default the one
        given to the constructor) the answers are the texts it returns for the very pictures of the
        batch (augmented ones included), kept as ``s2ms_targets``; otherwise the records' own."""
        import torch

        retarget = retarget if retarget is not None else self.retarget
        encs = [self._pixels(r) for r in records]
        texts = list(retarget(records, encs)) if retarget is not None else [r.target for r in records]
        items = [self._item(r, e, t) for r, e, t in zip(records, encs, texts)]
        width = max(len(it["input_ids"]) for it in items)

        def padded(key: str, fill: int):
            return torch.stack([torch.cat([it[key], torch.full((width - len(it[key]),), fill, dtype=it[key].dtype)]) for it in items])

        batch: dict[str, Any] = {
            "input_ids": padded("input_ids", self.pad),
            "labels": padded("labels", IGNORE),
            "attention_mask": torch.stack([
                torch.cat([torch.ones(len(it["input_ids"]), dtype=torch.long), torch.zeros(width - len(it["input_ids"]), dtype=torch.long)])
                for it in items
            ]),
        }
        for k in ("mm_token_type_ids", "token_type_ids"):
            if k in items[0]:
                batch[k] = padded(k, 0)
        # Pixel tensors: Qwen stacks patches of all images along dim 0, LLaVA-style models stack
        # images along dim 0; concatenation is right for both.
        for k in items[0]["extra"]:
            batch[k] = torch.cat([it["extra"][k] for it in items], dim=0)
        batch["s2ms_gt"] = [r.gt for r in records]
        if retarget is not None:
            batch["s2ms_targets"] = texts
        return batch
