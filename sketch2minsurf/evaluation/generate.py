"""Batched generation of descriptions: a trained row's model on the records of a test set.

:func:`load_training` reads a training folder (``train.json`` of the ``train`` stage) and
:func:`~sketch2minsurf.models.load.load_model` loads its base model with the LoRA adapter merged in. :func:`generate_texts`
then writes ``samples`` descriptions per record, ``batch_size`` prompts per ``generate`` call.

Batches are **left**-padded: every prompt ends at the same column, so the generated tokens of all
rows start together and the new tokens are ``ids[:, prompt_width:]``. Qwen2-VL's M-RoPE index
(``get_rope_index`` in transformers 5) computes each row's 3-D positions on its unpadded tokens
(it masks with ``attention_mask``) and keeps a per-row offset for the decoding steps, so padding
changes no position; LLaVA-style models use ordinary positions from the attention mask. The test
suite checks that greedy output batched equals greedy output one record at a time.

Sampling uses the row's temperature and top-p (temperature 0 is greedy decoding) and is seeded
with ``torch.manual_seed``, so a rerun with the same settings repeats its texts. Records are
repeated ``samples`` times inside the batches instead of using ``num_return_sequences``: that
keeps the images of multi-image records in order for every architecture.

With ``grammar`` (a :class:`~sketch2minsurf.grammar.TokenGrammar` of the row's version),
every step's logits are masked to the tokens the description grammar allows
(:class:`GrammarLogitsProcessor`): the mask comes before temperature and top-p in
transformers' processor list, so sampling draws from the allowed tokens only, and every text
that ends within ``max_new_tokens`` parses.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from sketch2minsurf.models.load import load_model

# load_model: the models' own loader, re-exported
__all__ = ["TrainingInfo", "load_training", "load_model", "generate_texts", "GrammarLogitsProcessor", "token_grammar"]


@dataclass(frozen=True)
class TrainingInfo:
    """What ``train.json`` says about a training folder (see docs/evaluation-contract.md)."""

    folder: Path
    adapter: Path | None
    base_model: Path
    version: str
    recipe: str
    runs: dict[str, str]
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def prompt(self) -> str | None:
        """The prompt name that replaced the dataset's during training, or ``None``."""
        return self.params.get("prompt")

    @property
    def steps(self) -> int:
        """Optimiser steps of every stage the recipe ran (:func:`~sketch2minsurf.training.params.stage_names`)."""
        from sketch2minsurf.training.params import stage_names

        return int(sum(int((self.params.get(s) or {}).get("steps", 0)) for s in stage_names(self.recipe)))

    def beta(self, stage: str) -> float:
        """``stage1`` / ``stage2`` beta; a single-stage recipe has one beta (0 by default) for both."""
        from sketch2minsurf.training.params import stage_names

        names = stage_names(self.recipe)
        key = stage if stage in names else names[0]
        return float((self.params.get(key) or {}).get("beta", 0.0))


def _resolve(path: str, folder: Path) -> Path:
    """A path from ``train.json``: as written (relative to the working directory, as DVC runs
    the stages), else relative to the repository the training folder lies in."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    for up in folder.resolve().parents:
        if (up / p).exists():
            return up / p
    return p


def load_training(train_dir: str | Path) -> TrainingInfo:
    """The training folder's ``train.json``; a missing or incomplete one names the stage to run."""
    folder = Path(train_dir)
    path = folder / "train.json"
    if not path.is_file():
        raise ValueError(f"{path}: missing; train the row first (dvc repro train@<training>)")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); rerun the training stage") from e
    missing = [k for k in ("adapter", "base_model", "version", "recipe") if k not in d]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)}; rerun the training stage (tasks.train) to rewrite it")
    adapter = folder / d["adapter"] if d["adapter"] else None
    if adapter is not None and not adapter.is_dir():
        raise ValueError(f"{adapter}: the adapter train.json names is missing; rerun the training stage")
    return TrainingInfo(folder, adapter, _resolve(d["base_model"], folder), d["version"], d["recipe"],
                        {k: str(v) for k, v in (d.get("runs") or {}).items()}, d.get("params") or {})


class _Padding:
    """Left padding (and a pad token) on the processor's tokenizer for the ``with`` block."""

    def __init__(self, tokenizer):
        self.tok = tokenizer

    def __enter__(self) -> int:
        self.side = self.tok.padding_side
        self.pad = self.tok.pad_token
        self.tok.padding_side = "left"
        if self.tok.pad_token is None:
            self.tok.pad_token = self.tok.eos_token
        return self.tok.pad_token_id

    def __exit__(self, *exc) -> None:
        self.tok.padding_side = self.side
        if self.pad is None:
            self.tok.pad_token = None


class GrammarLogitsProcessor:
    """A logits processor for ``generate``: each row's next token is one the grammar allows.

    It follows every row of the batch through the grammar (the prompt is the width of the first
    call's ``input_ids``; each later call adds one token per row) and sets the logits of every
    other token to ``-inf``. A row whose description is whole may only end; once it has ended,
    ``generate`` pads it and its logits are left alone. Masks are cached per allowed set.
    """

    def __init__(self, grammar, batch_size: int):
        self.grammar = grammar
        self.states = [grammar.initial] * batch_size
        self.live = [True] * batch_size
        self._seen: int | None = None
        self._masks: dict[tuple[int, ...], Any] = {}

    def _mask(self, ids: tuple[int, ...], width: int, device):
        m = self._masks.get(ids)
        if m is None:
            import torch

            m = torch.ones(width, dtype=torch.bool, device=device)
            m[[i for i in ids if i < width]] = False  # True: masked out
            self._masks[ids] = m
        return m

    def __call__(self, input_ids, scores):
        import torch

        width = input_ids.shape[1]
        if self._seen is not None:
            last = input_ids[:, -1].tolist()
            for b, tok in enumerate(last):
                if not self.live[b]:
                    continue
                if self.grammar.grammar.accepting(self.states[b]):
                    self.live[b] = False  # the token was an end of sequence
                    continue
                nxt = self.grammar.feed(self.states[b], tok)
                if nxt is None:
                    raise RuntimeError(f"constrained decoding: token {tok} left the grammar (row {b}); "
                                       "another logits processor must have changed the mask")
                self.states[b] = nxt
        self._seen = width
        rows = [b for b in range(len(self.states)) if self.live[b]]
        if not rows:
            return scores
        vocab = scores.shape[-1]
        mask = torch.stack([self._mask(self.grammar.allowed(self.states[b]), vocab, scores.device) for b in rows])
        index = torch.tensor(rows, device=scores.device)
        scores = scores.clone()
        scores[index] = scores[index].masked_fill(mask, float("-inf"))
        return scores


def token_grammar(proc, version: str, limits=None):
    """The :class:`~sketch2minsurf.grammar.TokenGrammar` of ``version`` over ``proc``'s
    tokenizer, built once per tokenizer, version and limits (the vocabulary walk is the cost)."""
    from sketch2minsurf.grammar import GrammarLimits, TokenGrammar

    tok = getattr(proc, "tokenizer", proc)
    limits = limits or GrammarLimits()
    cache = tok.__dict__.setdefault("_s2ms_grammars", {})
    key = (version, limits)
    if key not in cache:
        cache[key] = TokenGrammar.from_tokenizer(tok, version, limits)
    return cache[key]


def generate_texts(model, proc, records: Sequence, *, batch_size: int = 16, max_new_tokens: int = 1024,
                   temperature: float = 0.0, top_p: float = 1.0, samples: int = 1, seed: int | None = 0,
                   progress: bool = True, desc: str = "generate", grammar=None) -> list[list[str]]:
    """``samples`` generated descriptions per record: ``out[i][k]`` is sample ``k`` of ``records[i]``.

    ``temperature`` 0 is greedy decoding (then every sample is the same text); ``seed`` seeds
    torch before the first batch (``None`` leaves the generator as it is). ``grammar`` (from
    :func:`token_grammar`) constrains every text to the description grammar.
    """
    import torch
    from PIL import Image
    from sketch2minsurf.progress import progress as progress_bar

    from sketch2minsurf.training.data import conversation

    if batch_size < 1 or samples < 1 or max_new_tokens < 1:
        raise ValueError(f"batch_size, samples and max_new_tokens must be >= 1 (got {batch_size}, {samples}, {max_new_tokens})")
    if seed is not None:
        torch.manual_seed(seed)
    sample = temperature > 0
    kw: dict[str, Any] = dict(do_sample=True, temperature=float(temperature), top_p=float(top_p)) if sample else dict(do_sample=False)
    jobs = [(i, k) for i in range(len(records)) for k in range(samples)]
    out: list[list[str]] = [[""] * samples for _ in records]
    templates: dict[tuple[int, str], str] = {}
    with _Padding(proc.tokenizer) as pad_id, torch.no_grad(), progress_bar(total=len(jobs), desc=desc, disable=not progress, unit="sample") as bar:
        for start in range(0, len(jobs), batch_size):
            batch = jobs[start:start + batch_size]
            texts, images = [], []
            for i, _ in batch:
                r = records[i]
                key = (len(r.images), r.prompt)
                if key not in templates:
                    templates[key] = proc.apply_chat_template(conversation(*key), tokenize=False, add_generation_prompt=True)
                texts.append(templates[key])
                images.extend(Image.open(p).convert("RGB") for p in r.images)
            enc = proc(text=texts, images=images, padding=True, return_tensors="pt").to(model.device)
            if grammar is not None:
                from transformers import LogitsProcessorList

                kw["logits_processor"] = LogitsProcessorList([GrammarLogitsProcessor(grammar, len(batch))])
                kw["eos_token_id"] = list(grammar.eos_ids)
            ids = model.generate(**enc, max_new_tokens=max_new_tokens, pad_token_id=pad_id, **kw)
            new = ids[:, enc["input_ids"].shape[1]:]
            for (i, k), row in zip(batch, proc.tokenizer.batch_decode(new, skip_special_tokens=True)):
                out[i][k] = row
            bar.update(len(batch))
    return out
