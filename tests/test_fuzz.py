"""A seeded 20,000-text run of benchmarks/fuzz_parse.py: no escapes, no contract violations and
no parse-path disagreements (the full run of a million texts is in benchmarks/RESULTS-fuzz.md)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

FUZZ = Path(__file__).resolve().parent.parent / "benchmarks" / "fuzz_parse.py"


def _fuzz():
    spec = importlib.util.spec_from_file_location("fuzz_parse", FUZZ)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_fuzz_finds_what_it_looks_for():
    # the counters are live: a parser that raised, or said different things with prose around
    # a text, would be counted (a check that cannot fail proves nothing)
    fuzz = _fuzz()
    from sketch2minsurf.description import ParseResult

    assert fuzz._contract(ParseResult("ok", None)) is not None
    assert fuzz._contract(ParseResult("parse_failed", None, None)) is not None
    assert fuzz._contract(ParseResult("parse_failed", None, "fine")) is None
    assert fuzz._contract(ParseResult("parse_failed", None, "unexpected KeyError: 'x'")) is not None
    assert "[" * 100_000 in fuzz.hostile_cases()[1]


@pytest.mark.slow
def test_seeded_fuzz_of_parse_and_score_has_no_escapes():
    out = _fuzz().run(20_000, seed=1, subjects=32)
    assert out["texts"] == 20_000 and sum(out["kinds"].values()) == 20_000
    assert set(out["kinds"]) == {"mutated", "structured", "junk", "hostile"}
    assert out["escapes"] == 0, out["examples"]
    assert out["violations"] == 0, out["examples"]
    assert out["disagreements"] == 0, out["examples"]
    assert min(out["statuses"].values()) > 0  # every status occurs: the texts reach every rule
