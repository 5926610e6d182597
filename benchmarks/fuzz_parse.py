"""Fuzz the description parser and the scorer with hostile texts (run on demand; CI runs a short one).

    .venv/bin/python benchmarks/fuzz_parse.py [--n 1000000] [--seed 0] [--subjects 64] [--json]

Every text goes through :func:`~sketch2minsurf.description.parse` (with a random version or
none) and the result through :func:`~sketch2minsurf.scoring.score_sample` against a generated
ground truth. The texts, all drawn from one seeded ``random.Random``:

- ``mutated``: a real description (:func:`~sketch2minsurf.description.describe` of a generated
  subject, any version) with text-level damage: cuts, insertions of random or hostile tokens,
  repeats, truncation, prose around it;
- ``structured``: the description's JSON object with one value replaced by a hostile value
  (booleans, integers beyond int64 and float64, 1e300, non-numbers, nested lists), written
  compact, spaced or indented; the same object is also parsed with prose around it, and the two
  statuses must agree (a parse-path disagreement);
- ``junk``: random characters, bytes and JSON-ish punctuation;
- ``hostile``: the fixed cases of docs/cli.md's limits (100,000-deep nesting, a million-character
  key, a 400-digit number, ``"size": [0.1, []]``, ...), each repeated now and then.

It counts, and prints the first few of each:

- escapes: an exception out of ``parse`` or ``score_sample``;
- violations: a result that breaks the contract (status not ok/parse_failed/invalid, a skeleton
  without ok or ok without a skeleton, a reason that is missing, longer than 200 characters,
  not one line or from the parser's last-resort catch (``unexpected ...``), a metric outside
  [0, 1]);
- disagreements: a structured object whose status changes with prose around it.

Exit status 1 when any count is not zero. The seed fixes every text, so a reported case can be
reproduced with the same ``--seed`` and ``--n``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any, Iterator

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sketch2minsurf.description import MAX_REASON, VERSIONS, describe, description_dict, parse  # noqa: E402
from sketch2minsurf.scoring import score_sample  # noqa: E402
from sketch2minsurf.subjects import generate_subject  # noqa: E402

STATUSES = {"ok", "parse_failed", "invalid"}
VERSION_CHOICES = [None, *VERSIONS]
HOSTILE_VALUES: list[Any] = [
    True, False, None, 2.0, 1.0, 0.5, 3, -1, 2**63 + 1, 2**64 + 1, 10**30, -(10**30), 10**400,
    1e300, -1e300, 1.4e154, 5e-324, -1e7, 1e6, "a", "", [], [1], [[0]], {}, {"x": 1},
]
HOSTILE_TOKENS = [
    "true", "false", "null", "NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e300", "1.4e154",
    "9" * 400, "-" + "9" * 30, "18446744073709551617", "2.0", "[]", "[[]]", "{}", "[", "]", "{", "}",
    ",", ":", '"', "\\", '"adjacency"', '"x"', '"size"', '"node_count"', "[" * 50, "0" * 20,
]
PUNCT = '{}[],:"0123456789.-eE truefalsnu\n\t\\'


def hostile_cases() -> list[str]:
    """The fixed texts that once raised or ran unbounded."""
    base = '{"node_count":2,"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,0.1]}'
    return [
        '{"adjacency": ' + "[" * 100_000 + "]" * 100_000 + "}",
        "[" * 100_000,
        "{" * 50_000,
        '{"adjacency":[[0]],"x":[0],"y":[0],"z":[0],"' + "k" * 1_000_000 + '":1}',
        base.replace('"size":[0.1,0.1]', '"size":[0.1,[]]'),
        base.replace('"x":[0,1]', '"x":[' + "1" + "0" * 400 + ",1]"),
        base.replace('"x":[0,1]', '"x":[1.4e154,1]'),
        base.replace('"x":[0,1]', '"x":[1e300,-1e300]'),
        base.replace("[[0,1],[1,0]]", "[[0,true],[true,0]]"),
        base.replace('"node_count":2', '"node_count":2.0'),
        base.replace("[[0,1],[1,0]]", "[[0,%d],[1,0]]" % 10**30),
        base.replace("[[0,1],[1,0]]", "[[%d,1],[1,0]]" % (2**64 + 1)),
        "Answer: " + base.replace('"x":[0,1]', '"x":[%d,1]' % (2**64 + 5)) + " done",
        base.replace('"z":[0,0]', '"z":[5e-324,0]'),
        '{"adjacency":' + json.dumps([[0] * 300] * 300) + ',"x":[0],"y":[0],"z":[0]}',
    ]


def subjects_pool(count: int, seed: int) -> tuple[list[tuple[str, dict]], list]:
    """``(version, description dict)`` of ``count`` generated subjects in every version, and
    their skeletons as ground truths."""
    descs, truths = [], []
    for i in range(count):
        sk = generate_subject(seed, i).skeleton
        truths.append(sk)
        for v in VERSIONS:
            descs.append((v, description_dict(sk, v)))
    return descs, truths


def _mutate_text(rng: random.Random, text: str) -> str:
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(9)
        i = rng.randrange(len(text) + 1)
        j = min(len(text), i + rng.randint(1, 12))
        if op == 0:
            text = text[:i] + text[j:]
        elif op == 1:
            text = text[:i] + rng.choice(HOSTILE_TOKENS) + text[i:]
        elif op == 2:
            text = text[:i] + "".join(rng.choice(PUNCT) for _ in range(rng.randint(1, 8))) + text[i:]
        elif op == 3:
            text = text[:i] + text[i:j] * rng.randint(2, 4) + text[j:]
        elif op == 4:
            text = text[: rng.randrange(len(text) + 1)]
        elif op == 5:
            text = rng.choice(["Here is the skeleton: ", "```json\n", "true ", "{", "[1] "]) + text + rng.choice(
                ["", " Hope this helps!", "\n```", "}", " {\"adjacency\": [[0]]}"])
        elif op == 6:  # a number with another
            k = text.find(".", i)
            if k > 0:
                text = text[: k - 1] + rng.choice(HOSTILE_TOKENS[:12]) + text[k + 3:]
        elif op == 7:
            text = text.replace(" ", "", 1) if rng.random() < 0.5 else text.replace(",", ", ")
        else:
            text = text[:i] + chr(rng.randrange(0x20, 0x2FFF)) + text[i:]
    return text


def _mutate_object(rng: random.Random, d: dict) -> dict:
    d = json.loads(json.dumps(d))  # a deep copy of plain JSON
    key = rng.choice([*d, "node_count", "colour"])
    value = rng.choice(HOSTILE_VALUES)
    if key not in d or key in ("node_count", "colour") or rng.random() < 0.1:
        d[key] = value
    elif key == "adjacency":
        n = len(d[key])
        d[key][rng.randrange(n)][rng.randrange(n)] = value
    else:
        d[key][rng.randrange(len(d[key]))] = value
    return d


def _dump(rng: random.Random, d: dict) -> str:
    style = rng.randrange(3)
    if style == 0:
        return json.dumps(d, separators=(",", ":"))
    return json.dumps(d) if style == 1 else json.dumps(d, indent=1)


def texts(n: int, seed: int, pool: list[tuple[str, dict]]) -> Iterator[tuple[str, Any, str | None, str | None]]:
    """``(kind, text, version, prose_twin)``: ``prose_twin`` is the same object with prose
    around it, for structured texts only."""
    rng = random.Random(seed)
    hostile = hostile_cases()
    compact = [(v, describe_dict(d)) for v, d in pool]
    for _ in range(n):
        r = rng.random()
        version = rng.choice(VERSION_CHOICES)
        if r < 0.45:
            v, t = rng.choice(compact)
            yield "mutated", _mutate_text(rng, t), v if rng.random() < 0.8 else version, None
        elif r < 0.80:
            v, d = rng.choice(pool)
            text = _dump(rng, _mutate_object(rng, d))
            yield "structured", text, v, "Answer: " + text + " (that is all)"
        elif r < 0.995:
            k = rng.randint(0, 200)
            if rng.random() < 0.2:
                yield "junk", bytes(rng.randrange(256) for _ in range(k)), version, None
            else:
                yield "junk", "".join(rng.choice(PUNCT) for _ in range(k)), version, None
        else:
            yield "hostile", rng.choice(hostile), version, None


def describe_dict(d: dict) -> str:
    return json.dumps(d, separators=(",", ":"))


def _contract(res) -> str | None:
    if res.status not in STATUSES:
        return f"status {res.status!r}"
    if res.ok != (res.skeleton is not None):
        return "skeleton present iff ok broken"
    if res.ok:
        return None if res.reason is None else "ok with a reason"
    if not isinstance(res.reason, str) or not res.reason:
        return "failure without a reason"
    if len(res.reason) > MAX_REASON or "\n" in res.reason:
        return f"reason of {len(res.reason)} characters or several lines"
    if res.reason.startswith("unexpected "):  # the parser's last-resort catch: an unforeseen path
        return f"unforeseen failure: {res.reason[:80]}"
    return None


def run(n: int, seed: int, subjects: int = 64, keep: int = 5) -> dict[str, Any]:
    t0 = time.perf_counter()
    pool, truths = subjects_pool(subjects, seed)
    setup = time.perf_counter() - t0
    counts: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    examples: dict[str, list[str]] = {"escapes": [], "violations": [], "disagreements": []}
    rng = random.Random(seed + 1)

    def note(what: str, text: Any, detail: str) -> None:
        counts[what] += 1
        if len(examples[what]) < keep:
            examples[what].append(f"{detail} | text {ascii(text)[:160]}")

    t1 = time.perf_counter()
    for kind, text, version, twin in texts(n, seed, pool):
        kinds[kind] += 1
        try:
            res = parse(text, version)
        except Exception as e:  # an escape is what this script exists to find
            note("escapes", text, f"parse: {type(e).__name__}: {e}"[:200])
            continue
        counts[res.status] += 1
        bad = _contract(res)
        if bad:
            note("violations", text, f"parse: {bad}")
        if twin is not None:
            try:
                other = parse(twin, version)
            except Exception as e:
                note("escapes", twin, f"parse: {type(e).__name__}: {e}"[:200])
            else:
                if other.status != res.status:
                    note("disagreements", text, f"{res.label[:60]} vs with prose {other.label[:60]}")
        gt = truths[rng.randrange(len(truths))]
        try:
            sc = score_sample(res, gt)
        except Exception as e:
            note("escapes", text, f"score_sample: {type(e).__name__}: {e} {traceback.format_exc(limit=-1)!r}"[:300])
            continue
        if not all(isinstance(v, float) and math.isfinite(v) and 0.0 <= v <= 1.0 for v in sc.metrics.values()):
            note("violations", text, f"score_sample: metrics {sc.metrics}")
    seconds = time.perf_counter() - t1
    return {
        "command": f"benchmarks/fuzz_parse.py --n {n} --seed {seed} --subjects {subjects}",
        "texts": n,
        "kinds": dict(kinds),
        "statuses": {s: counts[s] for s in sorted(STATUSES)},
        "escapes": counts["escapes"],
        "violations": counts["violations"],
        "disagreements": counts["disagreements"],
        "examples": {k: v for k, v in examples.items() if v},
        "setup_seconds": round(setup, 2),
        "seconds": round(seconds, 2),
        "texts_per_second": round(n / seconds) if seconds else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="texts to run (default 1,000,000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--subjects", type=int, default=64, help="generated subjects whose descriptions are mutated")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    a = ap.parse_args(argv)
    if a.n < 1 or a.subjects < 1:
        ap.error("--n and --subjects must be at least 1")
    out = run(a.n, a.seed, a.subjects)
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{out['command']}: {out['texts']} texts in {out['seconds']} s ({out['texts_per_second']}/s)")
        print(f"kinds {out['kinds']}; statuses {out['statuses']}")
        print(f"escapes {out['escapes']}, violations {out['violations']}, disagreements {out['disagreements']}")
        for what, lines in out["examples"].items():
            for line in lines:
                print(f"  {what}: {line}")
    return 1 if out["escapes"] or out["violations"] or out["disagreements"] else 0


if __name__ == "__main__":
    sys.exit(main())
