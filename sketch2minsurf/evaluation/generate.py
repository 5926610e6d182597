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
__all__ = ["TrainingInfo", "load_training", "load_model", "generate_texts", "GrammarLogitsProcessor", "SeededSampler", "uniforms_for",
           "token_grammar"]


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
    ``generate`` pads it whatever is chosen, so its row is masked to the end-of-sequence ids
    (which keeps the allowed sets of a step small for :class:`SeededSampler`). Masks are cached
    per allowed set; a step's rows are masked with one ``index_select`` of the cached rows.
    """

    def __init__(self, grammar, batch_size: int):
        self.grammar = grammar
        self.states = [grammar.initial] * batch_size
        self.live = [True] * batch_size
        self._seen: int | None = None
        self._slot: dict[tuple[int, ...], int] = {}  # allowed set -> row of self._table
        self._rows: list[Any] = []
        self._table = None
        self._end = None  # the slot of the end-of-sequence set

    def select(self, rows) -> None:
        """Keep only batch rows ``rows`` (in that order): the others have ended and left the batch."""
        self.states = [self.states[i] for i in rows]
        self.live = [self.live[i] for i in rows]

    def _index(self, ids: tuple[int, ...], width: int, device) -> int:
        k = self._slot.get(ids)
        if k is None:
            import torch

            row = torch.full((width,), float("-inf"), device=device)
            row[[i for i in ids if i < width]] = 0.0
            k = self._slot[ids] = len(self._rows)
            self._rows.append(row)
            self._table = None
        return k

    def __call__(self, input_ids, scores):
        import torch

        width = input_ids.shape[1]
        g = self.grammar
        if self._seen is not None:
            last = input_ids[:, -1].tolist()
            accepting, feed = g.grammar.accepting, g.feed
            for b, tok in enumerate(last):
                if not self.live[b]:
                    continue
                if accepting(self.states[b]):
                    self.live[b] = False  # the token was an end of sequence
                    continue
                nxt = feed(self.states[b], tok)
                if nxt is None:
                    raise RuntimeError(f"constrained decoding: token {tok} left the grammar (row {b}); "
                                       "another logits processor must have changed the mask")
                self.states[b] = nxt
        self._seen = width
        vocab = scores.shape[-1]
        if self._end is None:
            self._end = self._index(tuple(g.eos_ids), vocab, scores.device)
        slots = [self._index(g.allowed(s), vocab, scores.device) if live else self._end
                 for s, live in zip(self.states, self.live)]
        if self._table is None:
            self._table = torch.stack(self._rows)
        # An additive mask: 0 where allowed, -inf elsewhere (one gather, no per-row clone).
        return scores + self._table.index_select(0, torch.tensor(slots, device=scores.device)).to(scores.dtype)


class SeededSampler:
    """Temperature and top-p sampling as the last logits processor of a greedy ``generate``.

    Row ``b`` draws its ``t``-th token with ``uniforms[b, t]`` (inverse transform sampling over
    the tokens top-p keeps, the same distribution as transformers' temperature and top-p
    warpers with ``torch.multinomial``), and the returned scores are ``-inf`` but for the drawn
    token, so greedy decoding picks it. One random stream per row, drawn from
    ``(seed, record, sample)``, makes a sample's text independent of the batch it was in, and
    the allowed sets of constrained decoding are small, so the draw sorts only the ``k`` largest
    probabilities (``k`` the widest allowed set of the step) instead of the whole vocabulary.
    """

    def __init__(self, uniforms, temperature: float, top_p: float):
        import torch

        if temperature <= 0 or not 0 < top_p <= 1:
            raise ValueError(f"SeededSampler needs temperature > 0 and 0 < top_p <= 1 (got {temperature}, {top_p})")
        self.u = torch.as_tensor(uniforms, dtype=torch.float64)
        self.temperature = float(temperature)
        self.top_p = float(top_p)
        self.step = 0

    def select(self, rows) -> None:
        """Keep only batch rows ``rows`` (their streams go on at the same step)."""
        import torch

        self.u = self.u.index_select(0, torch.as_tensor(list(rows), dtype=torch.long))

    def __call__(self, input_ids, scores):
        import torch

        if self.step >= self.u.shape[1]:
            raise RuntimeError(f"SeededSampler: step {self.step} beyond the {self.u.shape[1]} uniforms drawn (max_new_tokens)")
        u = self.u[:, self.step].to(scores.device)
        self.step += 1
        logits = scores.float() / self.temperature
        k = int(torch.isfinite(logits).sum(-1).max())
        probs = torch.softmax(logits, dim=-1)
        top, idx = torch.topk(probs, max(k, 1), dim=-1) if k < probs.shape[-1] else torch.sort(probs, dim=-1, descending=True)
        top = top.double()
        cum = top.cumsum(-1)
        # top-p keeps a token while the mass of the more probable ones is below top_p (always the first)
        kept = torch.where(cum - top < self.top_p, top, torch.zeros_like(top))
        ck = kept.cumsum(-1)
        target = (u * ck[:, -1]).unsqueeze(-1)
        j = torch.searchsorted(ck, target, right=True).clamp_(max=k - 1 if k > 0 else 0)
        j = torch.minimum(j, (kept > 0).sum(-1, keepdim=True) - 1)
        token = idx.gather(1, j)
        out = torch.full_like(scores, float("-inf"))
        return out.scatter_(1, token, 0.0)


def uniforms_for(jobs: Sequence[tuple[int, int]], steps: int, seed: int):
    """``(len(jobs), steps)`` uniforms in [0, 1): job ``(record, sample)``'s stream depends on
    ``(seed, record, sample)`` alone (numpy's PCG64 seeded with the three)."""
    import numpy as np

    return np.stack([np.random.default_rng([seed, i, k]).random(steps) for i, k in jobs]) if jobs else np.zeros((0, steps))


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


def _image_encoder(model):
    """The model's vision side as ``generate`` calls it before the prefill, when the model takes
    pre-encoded images (``mm_encoder_outputs``: LLaVA, FastVLM); else ``None`` (Qwen2-VL's
    M-RoPE positions come from the pixels' grid, so its processor's pixels go in as they are)."""
    import inspect

    supports = getattr(model, "_supports_mm_encoder_outputs", None)
    fn = getattr(model.base_model, "get_image_features", None)
    if supports is None or fn is None or not supports() or "image_grid_thw" in inspect.signature(fn).parameters:
        return None
    return fn


def _encode_images(model, proc, encoder, paths: Sequence[str], chunk: int):
    """The features of every distinct image (one ``(tokens, hidden)`` tensor each), each image
    decoded, resized and encoded once, ``chunk`` images per vision forward; and whether the model
    wants a batch's features as a list (LLaVA) or stacked (FastVLM)."""
    from PIL import Image

    feats: list = []
    as_list = False
    for s in range(0, len(paths), chunk):
        pics = [Image.open(p).convert("RGB") for p in paths[s:s + chunk]]
        pixels = proc.image_processor(images=pics, return_tensors="pt")["pixel_values"]
        pooled = encoder(pixel_values=pixels.to(model.device, model.dtype), return_dict=True).pooler_output
        as_list = isinstance(pooled, (list, tuple))
        feats.extend(pooled)
    return feats, as_list


def generate_texts(model, proc, records: Sequence, *, batch_size: int = 16, max_new_tokens: int = 1024,
                   temperature: float = 0.0, top_p: float = 1.0, samples: int = 1, seed: int | None = 0,
                   progress: bool = True, desc: str = "generate", grammar=None) -> list[list[str]]:
    """``samples`` generated descriptions per record: ``out[i][k]`` is sample ``k`` of ``records[i]``.

    ``temperature`` 0 is greedy decoding (then every sample is the same text); otherwise
    :class:`SeededSampler` draws sample ``k`` of record ``i`` from the stream of
    ``(seed, i, k)``, so a text does not depend on the batch size or on the other records
    (``seed`` ``None`` takes the stream's seed from torch's generator). ``grammar`` (from
    :func:`token_grammar`) constrains every text to the description grammar.

    Models that take pre-encoded images (:func:`_image_encoder`) get every distinct image
    encoded once, whatever ``samples`` is, and every record of a prompt template shares one
    tokenized prompt; the others go through their processor batch by batch.
    """
    import torch
    from sketch2minsurf.progress import progress as progress_bar
    from transformers import LogitsProcessorList

    from sketch2minsurf.training.data import conversation

    if batch_size < 1 or samples < 1 or max_new_tokens < 1:
        raise ValueError(f"batch_size, samples and max_new_tokens must be >= 1 (got {batch_size}, {samples}, {max_new_tokens})")
    sample = temperature > 0
    if sample and seed is None:
        seed = int(torch.randint(0, 2**62, ()).item())
    jobs = [(i, k) for i in range(len(records)) for k in range(samples)]
    out: list[list[str]] = [[""] * samples for _ in records]
    templates: dict[tuple[int, str], str] = {}

    def template(r) -> str:
        key = (len(r.images), r.prompt)
        if key not in templates:
            templates[key] = proc.apply_chat_template(conversation(*key), tokenize=False, add_generation_prompt=True)
        return templates[key]

    encoder = _image_encoder(model)
    with _Padding(proc.tokenizer) as pad_id, torch.no_grad(), progress_bar(total=len(jobs), desc=desc, disable=not progress, unit="sample") as bar:
        if encoder is not None:
            paths = list(dict.fromkeys(str(p) for r in records for p in r.images))
            where = {p: n for n, p in enumerate(paths)}
            feats, as_list = _encode_images(model, proc, encoder, paths, max(batch_size, 1))
            prompt_ids: dict[str, list[int]] = {}
            for r in records:
                t = template(r)
                if t not in prompt_ids:
                    from PIL import Image

                    enc = proc(text=[t], images=[Image.open(p).convert("RGB") for p in r.images], return_tensors="pt")
                    prompt_ids[t] = enc["input_ids"][0].tolist()
        for start in range(0, len(jobs), batch_size):
            batch = jobs[start:start + batch_size]
            kw: dict[str, Any] = dict(do_sample=False, pad_token_id=pad_id)
            if encoder is not None:
                from transformers.modeling_outputs import BaseModelOutputWithPooling

                rows = [prompt_ids[template(records[i])] for i, _ in batch]
                width = max(map(len, rows))
                ids = torch.full((len(rows), width), pad_id, dtype=torch.long)
                mask = torch.zeros((len(rows), width), dtype=torch.long)
                for b, row in enumerate(rows):
                    ids[b, width - len(row):] = torch.tensor(row)
                    mask[b, width - len(row):] = 1
                mine = [feats[where[str(p)]] for i, _ in batch for p in records[i].images]
                enc = {"input_ids": ids.to(model.device), "attention_mask": mask.to(model.device),
                       "mm_encoder_outputs": {"image": BaseModelOutputWithPooling(pooler_output=mine if as_list else torch.stack(mine))}}
            else:
                from PIL import Image

                texts = [template(records[i]) for i, _ in batch]
                images = [Image.open(p).convert("RGB") for i, _ in batch for p in records[i].images]
                enc = proc(text=texts, images=images, padding=True, return_tensors="pt").to(model.device)
            processors = []
            if grammar is not None:
                processors.append(GrammarLogitsProcessor(grammar, len(batch)))
                kw["eos_token_id"] = list(grammar.eos_ids)
            if sample:
                processors.append(SeededSampler(uniforms_for(batch, max_new_tokens, seed), temperature, top_p))
            if processors:
                kw["logits_processor"] = LogitsProcessorList(processors)
            # Plain-position models continue in rounds without the rows that have ended (a model
            # with per-row state of its own, the node-token FastVLM's copy head, drops it with
            # select_rows); Qwen's M-RoPE offsets are kept per batch row inside the model, so its
            # batch stays whole.
            step = ROUND_TOKENS if encoder is not None or hasattr(model, "select_rows") else max_new_tokens
            new = _generate_in_rounds(model, enc, kw, processors, max_new_tokens, step, _eos_ids(model, kw))
            for (i, k), row in zip(batch, proc.tokenizer.batch_decode(new, skip_special_tokens=True)):
                out[i][k] = row
            bar.update(len(batch))
    return out


#: New tokens per ``generate`` call before the rows that have ended leave the batch.
ROUND_TOKENS = 24


def _eos_ids(model, kw) -> list[int]:
    eos = kw.get("eos_token_id", model.generation_config.eos_token_id)
    return [] if eos is None else [int(e) for e in (eos if isinstance(eos, (list, tuple)) else [eos])]


def _generate_in_rounds(model, enc, kw, processors, max_new_tokens: int, step: int, eos: Sequence[int]) -> list[list[int]]:
    """The new tokens of every row of ``enc``: ``generate`` called for ``step`` tokens at a time,
    each call continuing from the last one's KV cache with only the rows that have not ended.

    A batch of descriptions ends at its longest one (a 16-node matrix is ten times a 3-node
    one's), and ``generate`` keeps computing every ended row until then; here each round drops
    them from the cache, the attention mask and the logits processors (``select``), so the
    steps after the short descriptions cost only the long ones. The texts are those of one
    ``generate`` call: a row's positions and cache do not depend on the rows beside it.
    """
    import torch

    ids, mask = enc["input_ids"], enc["attention_mask"]
    extra = {k: v for k, v in enc.items() if k not in ("input_ids", "attention_mask")}
    rows = list(range(ids.shape[0]))
    tokens: list[list[int]] = [[] for _ in rows]
    eos_t = torch.tensor(list(eos) or [-1], device=ids.device)
    cache, done = None, 0
    while rows and done < max_new_tokens:
        n = min(step, max_new_tokens - done)
        res = model.generate(input_ids=ids, attention_mask=mask, cache=cache, max_new_tokens=n,
                             return_dict_in_generate=True, **extra, **kw)
        new = res.sequences[:, ids.shape[1]:]
        done += n
        for j, r in enumerate(rows):
            tokens[r].extend(new[j].tolist())
        ended = torch.isin(new, eos_t).any(dim=1) | (new.shape[1] < n)
        keep = (~ended).nonzero().flatten()
        if keep.numel() == 0 or done >= max_new_tokens:
            break
        cache = res.cache
        if keep.numel() < len(rows):
            cache.batch_select_indices(keep)
            if hasattr(model, "select_rows"):
                model.select_rows(keep)
            for p in processors:
                p.select(keep.tolist())
            rows = [rows[j] for j in keep.tolist()]
        ids = res.sequences.index_select(0, keep)
        mask = torch.cat([mask.index_select(0, keep), torch.ones((len(rows), new.shape[1]), dtype=mask.dtype, device=mask.device)], 1)
        extra = {}  # the images are in the cache now
    return tokens
