"""Constrained decoding: the description grammar, its token masks, and generation under it."""

from __future__ import annotations

import random

import numpy as np
import pytest

from sketch2minsurf.description import describe, get_version, parse
from sketch2minsurf.grammar import DescriptionGrammar, GrammarLimits, TokenGrammar
from sketch2minsurf.subjects import generate_subjects

VERSIONS = ("v1", "v2", "v3", "v4")


@pytest.fixture(scope="module")
def skeletons():
    return [s.skeleton for s in generate_subjects(3, 60)]


def _accepts(version: str, text: str, limits: GrammarLimits | None = None) -> bool:
    return DescriptionGrammar(version, limits).accepts(text)


@pytest.mark.parametrize("version", VERSIONS)
def test_every_description_the_datasets_hold_is_in_the_grammar(version, skeletons):
    for sk in skeletons:
        assert _accepts(version, describe(sk, version)), describe(sk, version)


RING3 = ('{"node_count":3,"adjacency":[[0,1,2],[1,0,1],[2,1,0]],"x":[0.0,1.0,-0.5],"y":[0.25,0.5,0.0],'
         '"z":[0.0,0.0,0.0],"size":[0.1,0.12,0.08]}')


@pytest.mark.parametrize("text, why", [
    (RING3.replace("[1,0,1]", "[2,0,1]"), "lower triangle does not mirror the upper one"),
    (RING3.replace("[[0,1,2]", "[[1,1,2]"), "nonzero diagonal"),
    (RING3.replace('"node_count":3', '"node_count":4'), "rows shorter than node_count"),
    (RING3.replace("[0.0,1.0,-0.5]", "[0.0,1.0]"), "array one number short"),
    (RING3.replace('"z":[0.0,0.0,0.0]', '"x":[0.0,0.0,0.0]'), "repeated key instead of z"),
    (RING3.replace(",", ", "), "spaces"),
    (RING3.replace("0.08]", "0.0]"), "a size of zero"),
    (RING3.replace("0.08]", "0.00]"), "a size of zero, two decimals"),
    (RING3.replace("-0.5", "-12.5"), "coordinate beyond the limit"),
    (RING3.replace("-0.5", "-0.555"), "three decimals"),
    (RING3.replace("-0.5", "-05.5"), "leading zero"),
    (RING3.replace("1.0,-0.5", "1,-0.5"), "no decimal point"),
    (RING3[:-1], "unclosed object"),
    (RING3 + " ", "text after the object"),
])
def test_the_grammar_refuses_what_would_not_parse_or_breaks_a_bound(text, why):
    assert _accepts("v4", RING3)
    assert not _accepts("v4", text), why


def test_node_bounds_and_v1_row_length():
    limits = GrammarLimits(min_nodes=3, max_nodes=4)
    two = '{"node_count":2,"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}'
    assert _accepts("v2", two) and not _accepts("v2", two, limits)
    v1 = '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}'
    assert _accepts("v1", v1) and not _accepts("v1", v1, limits)
    assert not _accepts("v1", v1.replace('"x":[0.0,1.0]', '"x":[0.0,1.0,2.0]'))  # the first row set N = 2
    from sketch2minsurf.evaluation.params import EvaluateParams

    with pytest.raises(ValueError, match="min_nodes <= max_nodes"):
        GrammarLimits(min_nodes=5, max_nodes=4)
    with pytest.raises(ValueError, match=r"evaluate.grammar: unknown key\(s\) \['max_node'\]"):
        EvaluateParams.from_dict({"grammar": {"max_node": 3}})
    with pytest.raises(ValueError, match="evaluate.constrained"):
        EvaluateParams.from_dict({"constrained": "yes"})
    assert EvaluateParams.from_dict({"grammar": {"max_nodes": 20}}).grammar == GrammarLimits(max_nodes=20)


def _char_vocab() -> list[str]:
    """A vocabulary like a byte-level BPE's: every character alone, plus merged pieces that
    cross entries and keys."""
    chars = list('{}[],:"-.0123456789abcdefghijklmnopqrstuvwxyz_ ')
    pieces = ['{"node_count":', '{"adjacency":[[', ',"adjacency":[[', "0,", "1,", "2,", "0,0,", "0,0,0,0,",
              "0,1,", "1,0,", "0]", "],[", "]],", '],"x":[', '],"y":[', '],"z":[', '],"size":[', "]}",
              "-0.", "0.", "0.1", "0.12", "-0.35", "1.0", "12", "3,", '3,"adjacency":[[0,']
    return [None] + chars + pieces  # id 0: a special token


@pytest.mark.parametrize("version", VERSIONS)
def test_random_walks_over_allowed_tokens_always_finish_and_parse(version):
    vocab = _char_vocab()
    eos = len(vocab)
    tg = TokenGrammar(DescriptionGrammar(version, GrammarLimits(max_nodes=6)), vocab + [None], [eos])
    rng = random.Random(0)
    for _ in range(150):
        state, text = tg.initial, ""
        for _ in range(2000):
            ids = tg.allowed(state)
            assert ids, f"dead end after {text!r}"
            assert ids == tg.generic_allowed(state), text  # the matrix template and the cache are exact
            tid = rng.choice(ids)
            if tid == eos:
                break
            state = tg.feed(state, tid)
            assert state is not None
            text += vocab[tid]
        else:
            pytest.fail(f"no end after 2000 tokens: {text[:80]!r}")
        pr = parse(text, version)
        assert pr.ok, (pr.label, text)
        assert 2 <= pr.skeleton.n_nodes <= 6
        if get_version(version).sizes:
            assert (pr.skeleton.sizes > 0).all()
        assert tg.accepts(text)


def test_the_tokenizer_writes_every_training_target_inside_the_grammar(model, records):
    """The token sequence the model is trained on is allowed step by step: the mask never
    forbids what the model learnt to write."""
    from sketch2minsurf.evaluation.generate import token_grammar

    _, proc = model
    tg = token_grammar(proc, "v4")
    for rec in records:
        ids = proc.tokenizer(rec.target, add_special_tokens=False)["input_ids"]
        state = tg.initial
        for tid in ids:
            assert tid in tg.allowed(state)
            assert tg.allowed(state) == tg.generic_allowed(state)
            state = tg.feed(state, tid)
        assert set(tg.allowed(state)) == set(tg.eos_ids)


def test_an_untrained_model_under_the_grammar_writes_only_descriptions(model, records):
    """Random weights write noise; under the grammar every sample parses, batched (left-padded)
    or one at a time, greedy or sampled, and a seed repeats its texts."""
    from sketch2minsurf.evaluation.generate import generate_texts, token_grammar

    net, proc = model
    limits = GrammarLimits(max_nodes=4)
    tg = token_grammar(proc, "v4", limits)
    free = generate_texts(net, proc, records, batch_size=3, max_new_tokens=40, progress=False)
    assert not any(parse(t[0], "v4").ok for t in free)
    kw = dict(max_new_tokens=400, progress=False, grammar=tg)
    greedy = generate_texts(net, proc, records, batch_size=3, **kw)
    assert greedy == generate_texts(net, proc, records, batch_size=1, **kw)
    sampled = generate_texts(net, proc, records, batch_size=3, temperature=1.0, top_p=0.95, samples=2, seed=4, **kw)
    again = generate_texts(net, proc, records, batch_size=3, temperature=1.0, top_p=0.95, samples=2, seed=4, **kw)
    assert sampled == again
    for texts in greedy + sampled:
        for t in texts:
            pr = parse(t, "v4")
            assert pr.ok, (pr.label, t)
            assert pr.skeleton.n_nodes <= 4
            assert np.isfinite(pr.skeleton.positions).all()
