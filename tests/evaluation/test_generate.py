"""Batched generation: left padding changes nothing, sampling is seeded, training folders load."""

from __future__ import annotations

import json

import pytest
from PIL import Image

import torch
from transformers import LogitsProcessorList

from sketch2minsurf.evaluation.generate import generate_texts, load_model, load_training
from sketch2minsurf.training.data import conversation, load_records


def test_greedy_batched_equals_one_at_a_time(model, records):
    net, proc = model
    prompts = [proc.apply_chat_template(conversation(1, r.prompt), tokenize=False, add_generation_prompt=True) for r in records]
    lengths = {len(proc(text=[p], images=[Image.open(r.images[0]).convert("RGB")])["input_ids"][0]) for p, r in zip(prompts, records)}
    assert len(lengths) == len(records)  # the batch really is padded
    batched = generate_texts(net, proc, records, batch_size=4, max_new_tokens=12, progress=False)
    single = generate_texts(net, proc, records, batch_size=1, max_new_tokens=12, progress=False)
    assert batched == single
    assert all(len(t) == 1 and t[0] for t in batched)
    assert proc.tokenizer.padding_side == "right"  # restored after generation


def test_sampling_is_seeded_and_gives_samples_per_record(model, records):
    net, proc = model
    kw = dict(batch_size=3, max_new_tokens=10, temperature=1.0, top_p=0.95, samples=2, progress=False)
    a = generate_texts(net, proc, records, seed=5, **kw)
    b = generate_texts(net, proc, records, seed=5, **kw)
    c = generate_texts(net, proc, records, seed=6, **kw)
    assert a == b and a != c
    assert [len(x) for x in a] == [2] * len(records)


def test_training_folder_is_read_and_checked(train_dir, tmp_path):
    info = load_training(train_dir)
    assert info.version == "v4" and info.recipe == "two_stage" and info.steps == 7
    assert (info.beta("stage1"), info.beta("stage2")) == (0.5, 1.6) and info.runs == {"stage1": "run-one", "stage2": "run-two"}
    with pytest.raises(ValueError, match="train the row first"):
        load_training(tmp_path)
    (tmp_path / "train.json").write_text(json.dumps({"adapter": "nowhere", "base_model": "m", "version": "v4", "recipe": "single"}))
    with pytest.raises(ValueError, match="adapter train.json names is missing"):
        load_training(tmp_path)


@pytest.mark.parametrize("arch", ["qwen2_5_vl", "llava", "fast_vlm"])
def test_left_padding_is_exact_for_the_other_architectures(arch, tiny_data, records, tmp_path):
    from tiny_fixtures import TINY_MODEL, tiny_model

    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny, processor_for, save_tiny
    from sketch2minsurf.models.tokenizer import train_tokenizer

    recs = load_records(tiny_data[0] / "train.jsonl")
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt], TINY_MODEL["vocab_size"])
    cfg = TinyModelConfig(**tiny_model(arch))
    save_tiny(build_tiny(cfg, tok, seed=1), processor_for(cfg, tok), tmp_path, {"kind": "tiny-test"})
    net, proc = load_model(tmp_path, dtype="float32")
    assert net.config.model_type == arch
    kw = dict(max_new_tokens=10, progress=False)
    assert generate_texts(net, proc, records, batch_size=4, **kw) == generate_texts(net, proc, records, batch_size=1, **kw)


def test_fast_vlm_encodes_each_image_once_and_samples_do_not_depend_on_the_batch(tiny_data, records, tmp_path):
    """FastVLM takes pre-encoded images: every distinct image goes through the vision tower once
    whatever ``samples`` is, rows that have ended leave the batch between rounds, and a sampled
    text is the same at batch size 1 and 4 (one random stream per record and sample)."""
    from tiny_fixtures import TINY_MODEL, tiny_model

    from sketch2minsurf.evaluation import generate as gen
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny, processor_for, save_tiny
    from sketch2minsurf.models.tokenizer import train_tokenizer

    recs = load_records(tiny_data[0] / "train.jsonl")
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt], TINY_MODEL["vocab_size"])
    cfg = TinyModelConfig(**tiny_model("fast_vlm"))
    save_tiny(build_tiny(cfg, tok, seed=1), processor_for(cfg, tok), tmp_path, {"kind": "tiny-test"})
    net, proc = load_model(tmp_path, dtype="float32")
    encoder = gen._image_encoder(net)
    assert encoder is not None
    seen: list[int] = []

    def counting(*a, **k):
        seen.append(k["pixel_values"].shape[0])
        return encoder(*a, **k)

    kw = dict(max_new_tokens=30, temperature=1.0, top_p=0.95, samples=3, seed=2, progress=False)
    orig = gen._image_encoder
    gen._image_encoder = lambda model: counting
    try:
        wide = generate_texts(net, proc, records, batch_size=4, **kw)
    finally:
        gen._image_encoder = orig
    assert sum(seen) == len({str(p) for r in records for p in r.images})  # once per image, not per sample
    old_round = gen.ROUND_TOKENS
    gen.ROUND_TOKENS = 7  # several rounds within 30 tokens
    try:
        assert generate_texts(net, proc, records, batch_size=1, **kw) == wide
        assert generate_texts(net, proc, records, batch_size=5, **kw) == wide
    finally:
        gen.ROUND_TOKENS = old_round
    assert generate_texts(net, proc, records, batch_size=4, **{**kw, "seed": 3}) != wide


class _ListOfNumbers:
    """A logits processor for a row writing a list of numbers: a number, then a comma, in turn
    (every number then is the copy head's choice); row ``b`` ends after ``ends[b]`` new tokens.
    ``select`` drops rows as generation's rounds do."""

    def __init__(self, number, comma: int, eos: int, ends):
        self.number, self.comma, self.eos, self.ends, self.start = number, comma, eos, list(ends), None

    def select(self, rows) -> None:
        self.ends = [self.ends[r] for r in rows]

    def __call__(self, input_ids, scores):
        if self.start is None:
            self.start = input_ids.shape[1]
        out = torch.full_like(scores, float("-inf"))
        for b, end in enumerate(self.ends):
            if input_ids.shape[1] - self.start >= end:
                out[b, self.eos] = 0.0
            elif self.number[input_ids[b, -1]]:
                out[b, self.comma] = 0.0
            else:
                out[b, self.number] = scores[b, self.number]
        return out


def test_the_copy_head_model_generates_in_rounds_as_it_does_alone(tiny_data, records, tmp_path):
    """The node-token FastVLM with its copy head keeps per-row state (which picture a row copies
    from, the list it is writing): when rows end, the others go on in rounds without them, and
    every row's tokens are those it gets alone."""
    from tiny_fixtures import tiny_model

    from sketch2minsurf.evaluation import generate as gen
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny, processor_for, save_tiny
    from sketch2minsurf.models.tokenizer import train_tokenizer

    recs = load_records(tiny_data[0] / "train.jsonl")
    # Every two-decimal number a token of its own, as in the datasets' tokenizer: the copy acts on those.
    numbers = [",".join(f"{v / 100:.2f}" for v in range(-100, 101))] * 3
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt] + numbers, 800)
    cfg = TinyModelConfig(**{**tiny_model("fast_vlm"), "node_tokens": 4, "vocab_size": 800})
    built = build_tiny(cfg, tok, seed=1)
    with torch.no_grad():  # a copy head that matters: strong, and different for every list and index
        built.copy_select.bias.zero_()
        built.copy_list_select.weight.normal_(0, 4.0, generator=torch.Generator().manual_seed(0))
        built.copy_index.weight.normal_(0, 4.0, generator=torch.Generator().manual_seed(1))
    save_tiny(built, processor_for(cfg, tok), tmp_path, {"kind": "tiny-test"})
    net, proc = load_model(tmp_path, dtype="float32")
    assert hasattr(net, "select_rows") and gen._image_encoder(net) is None
    number = net.copy_is_number.bool()
    comma, eos = tok.convert_tokens_to_ids(","), tok.convert_tokens_to_ids("<|im_end|>")
    ends = [9, 20, 31, 44][:len(records)]
    # Each row starts an x list; the rows that end leave the others to write theirs in rounds.
    texts = [proc.apply_chat_template(conversation(1, r.prompt), tokenize=False, add_generation_prompt=True) + '{"node_count":4,"x":['
             for r in records]
    images = [Image.open(r.images[0]).convert("RGB") for r in records]

    def run(rows, step):
        with gen._Padding(proc.tokenizer) as pad, torch.no_grad():
            enc = proc(text=[texts[i] for i in rows], images=[images[i] for i in rows], padding=True, return_tensors="pt")
            procs = [_ListOfNumbers(number, comma, eos, [ends[i] for i in rows])]
            kw = dict(do_sample=False, pad_token_id=pad, eos_token_id=[eos], logits_processor=LogitsProcessorList(procs))
            return gen._generate_in_rounds(net, enc, kw, procs, 60, step, [eos])

    def ended(tokens):  # a row's tokens up to its end (after it, the round pads)
        return tokens[:tokens.index(eos) + 1]

    together = [ended(t) for t in run(list(range(len(records))), 4)]
    alone = [ended(run([i], 60)[0]) for i in range(len(records))]
    assert [len(t) for t in together] == [e + 1 for e in ends]  # each row ends where it was told
    assert together == alone
