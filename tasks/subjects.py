"""DVC stage ``subjects``: draw the train, validation and test subject skeletons.

``make_subjects(params, out_dir)`` writes ``train.jsonl``, ``val.jsonl`` and ``test.jsonl`` under
``out_dir`` (one :class:`~sketch2minsurf.subjects.Subject` per line, world frame) and
``summary.json`` (counts, family and node-count histograms). The test subjects are drawn first,
then validation, then training, each from its own seed stream and each excluding every hash
drawn before it, so the three splits share no subject and the 100 test subjects stay the same
when the training size changes.

Run by ``dvc.yaml``::

    python -m tasks.subjects --params params.yaml --out data/subjects
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from sketch2minsurf.skeleton import atomic_write_text
from sketch2minsurf.subjects import SubjectConfig, generate_subjects
from sketch2minsurf.settings import reject_unknown_keys
from tasks._cli import load_section, run_stage

SPLITS = ("test", "val", "train")  # drawing order: test first, so it never depends on the rest


@dataclass(frozen=True)
class SubjectsParams:
    """``params.yaml`` section ``subjects``."""

    seed: int = field(default=2025, metadata={"help": "base seed; each split adds its own stream"})
    n_train: int = field(default=3000, metadata={"help": "training subjects (one sample each per version)"})
    n_val: int = field(default=150, metadata={"help": "validation subjects"})
    n_test: int = field(default=100, metadata={"help": "test subjects, shared by the five test sets"})
    generator: SubjectConfig = field(default_factory=SubjectConfig)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SubjectsParams":
        reject_unknown_keys(cls, d, "params subjects: unknown key(s)")
        kw = dict(d)
        kw["generator"] = SubjectConfig.from_dict(kw.get("generator") or {})
        p = cls(**kw)
        for k in ("n_train", "n_val", "n_test"):
            v = getattr(p, k)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"params subjects.{k} = {v!r}: must be an integer >= 0")
        return p

    def split_seed(self, split: str) -> int:
        return self.seed * 10 + SPLITS.index(split) + 1


def make_subjects(params: SubjectsParams, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Generate the three splits into ``out_dir``; returns the summary written beside them."""
    from sketch2minsurf.progress import progress as progress_bar

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seen: set[str] = set()
    summary: dict[str, Any] = {"seed": params.seed, "splits": {}}
    for split in SPLITS:
        n = getattr(params, f"n_{split}")
        lines, fam, nodes = [], Counter(), Counter()
        it = generate_subjects(params.split_seed(split), n, params.generator, exclude=seen)
        for s in progress_bar(it, total=n, desc=f"subjects {split}", unit="subject", disable=not progress, file=sys.stderr):
            seen.add(s.hash)
            d = {"id": f"{split}-{s.index:05d}", "split": split, **s.to_dict()}
            lines.append(json.dumps(d, separators=(",", ":")))
            fam[s.family] += 1
            nodes[s.skeleton.n_nodes] += 1
        atomic_write_text(out / f"{split}.jsonl", "".join(line + "\n" for line in lines))
        summary["splits"][split] = {
            "count": len(lines),
            "families": dict(sorted(fam.items())),
            "node_counts": {str(k): v for k, v in sorted(nodes.items())},
        }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, help="params.yaml to read the 'subjects' section from")
    ap.add_argument("--out", required=True, help="output folder (train/val/test .jsonl)")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)

    def body() -> None:
        params = SubjectsParams.from_dict(load_section(a.params, "subjects"))
        s = make_subjects(params, a.out, progress=not a.no_progress)["splits"]
        return f"made {a.out}: " + ", ".join(f"{s[k]['count']} {k}" for k in ("train", "val", "test") if k in s) + " subjects"

    return run_stage(body, out=a.out, clean_stale=True,
                     start=f"subjects: generating the train, val and test subjects of {a.params} into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
