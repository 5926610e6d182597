"""The tables as data: columns, cells and which cells are best, before any rendering.

A :class:`Table` holds the raw values (floats, ints, text, ``None`` for not measured); the
renderers in :mod:`.render` only format them, so Markdown, LaTeX and the JSON report cannot
disagree. Best values are compared at the printed precision (three decimals, as in the paper),
so two rows that print the same number are both bold, and a column where every row prints the
same number has no bold. The ablation table bolds the best of the whole table; the architecture
table the best within each architecture (single against two-stage), as the paper's second
table does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

from .store import EvalRow

__all__ = ["Column", "Table", "ablation_table", "architecture_table", "test_set_table", "TABLES", "DIGITS",
           "HEADLINE", "ordered_test_sets"]

DIGITS = 3
TABLES = ("ablation", "architecture")

# The paper's five headline metrics (its tables' columns), then this project's additions.
HEADLINE: tuple[tuple[str, str], ...] = (
    ("score", "Evaluation Score"),
    ("connect_acc", "Connection Acc"),
    ("position_acc", "Position Acc"),
    ("topology_similarity", "Topological Sim"),
    ("node_num_acc", "NodeNum Acc"),
)
_EXTRA: tuple[tuple[str, str, str], ...] = (
    ("nodesize_acc", "Node-size Acc", "max"),
    ("parse_failure_rate", "Parse-failure rate", "min"),
    ("manifold_rate", "Manifold rate", "max"),
    ("watertight_rate", "Watertight rate", "max"),
)
_STAGE = {"single": "Single", "two_stage": "Two-stage"}


@dataclass(frozen=True)
class Column:
    key: str
    header: str
    kind: str = "metric"        # text | int | metric | spread | interval (a (low, high) pair)
    best: str | None = None     # max | min | None (never bold)
    align: str = "r"            # l | c | r


@dataclass
class Table:
    name: str                   # ablation | architecture | ablation_test_sets | ...
    title: str
    columns: list[Column]
    rows: list[list[Any]]       # one list of raw values per row, in column order
    row_keys: list[str]
    groups: list[int] = field(default_factory=list)  # group index per row (architecture); bold is per group
    notes: list[str] = field(default_factory=list)
    bold_scope: str = "table"   # table | group

    def __post_init__(self) -> None:
        if not self.groups:
            self.groups = [0] * len(self.rows)

    def bold(self) -> list[list[bool]]:
        """Which cells are best in their column (within their group for ``bold_scope='group'``)."""
        out = [[False] * len(self.columns) for _ in self.rows]
        scopes: dict[int, list[int]] = {}
        for i, g in enumerate(self.groups):
            scopes.setdefault(g if self.bold_scope == "group" else 0, []).append(i)
        for j, col in enumerate(self.columns):
            if col.best is None:
                continue
            for members in scopes.values():
                vals = {i: round(self.rows[i][j], DIGITS) for i in members if isinstance(self.rows[i][j], (int, float))}
                if len(set(vals.values())) < 2:  # one row alone, or all equal: nothing stands out
                    continue
                target = max(vals.values()) if col.best == "max" else min(vals.values())
                for i, v in vals.items():
                    out[i][j] = v == target
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "title": self.title,
            "columns": [{"key": c.key, "header": c.header, "kind": c.kind, "best": c.best} for c in self.columns],
            "rows": [dict(zip([c.key for c in self.columns], r), row=k) for r, k in zip(self.rows, self.row_keys)],
            "bold": self.bold(),
        }


def _metric_columns() -> list[Column]:
    cols = [Column(HEADLINE[0][0], HEADLINE[0][1], best="max"),
            Column("score_ci", "Score CI", kind="interval"),
            Column("score_std", "Score ±std", kind="spread"),
            Column("seeds", "Seeds", kind="int", align="c"),
            Column("score_seed_mean", "Score, seed mean"),
            Column("score_seed_range", "Seed min–max", kind="interval")]
    cols += [Column(k, h, best="max") for k, h in HEADLINE[1:]]
    cols += [Column(k, h, best=b) for k, h, b in _EXTRA]
    return cols


# interval columns: the metrics of their two ends
_INTERVALS = {"score_ci": ("score_ci_low", "score_ci_high"), "score_seed_range": ("score_seed_min", "score_seed_max")}


def _value(r: EvalRow, key: str) -> Any:
    if key in _INTERVALS:
        low, high = (r.metric(k) for k in _INTERVALS[key])
        return None if low is None or high is None else (low, high)
    if key in ("score_seed_mean", "score_seed_range") and (r.metric("seeds") or 0) < 2:
        return None
    return r.metric(key)


def _metric_values(r: EvalRow, cols: Sequence[Column]) -> list[Any]:
    return [_value(r, c.key) for c in cols]


def _stage(r: EvalRow) -> str | None:
    return _STAGE.get(r.recipe) if r.trained else None


_NOTES = [
    "Values are means over the test sets (each test set's mean, then the mean of those); "
    "±std is the standard deviation of the score over the test sets.",
    "Score CI: the bootstrap interval (95 % unless evaluate.bootstrap says otherwise) of the score's mean over "
    "the test images. "
    "A row trained with several seeds (Seeds) shows its first seed's training in every column but the seed "
    "mean and min–max, which are over the seeds' Evaluation Scores.",
    "Best value per column in bold (lowest for the parse-failure rate). — : not measured "
    "(baselines are not trained; manifold and watertight rates come from decode_predictions, over parsed predictions).",
]


def ablation_table(rows: Iterable[EvalRow]) -> Table:
    """The paper's ablation table (tab:summary_results) plus node-size, parse and surface columns."""
    rows = [r for r in rows if "ablation" in r.tables]
    mcols = _metric_columns()
    cols = [Column("setting", "Model setting", "text", align="l"), Column("stage", "Training stage", "text", align="c"),
            Column("steps", "Training steps", "int", align="c"), *mcols]
    return Table(
        name="ablation", title="Ablation: model settings, averaged over the test sets", columns=cols,
        rows=[[f"{r.label} ({r.name})", _stage(r), r.steps, *_metric_values(r, mcols)] for r in rows],
        row_keys=[r.key for r in rows], notes=list(_NOTES),
    )


def architecture_table(rows: Iterable[EvalRow]) -> Table:
    """The paper's second table (tab:multi_model_comparison): per architecture, single-stage against
    two-stage (+Reward), architectures in the order of their first row."""
    rows = [r for r in rows if "architecture" in r.tables]
    arch_order: dict[str, int] = {}
    for r in rows:
        arch_order.setdefault(r.arch or r.key, len(arch_order))
    stage_rank = {"single": 0, "two_stage": 1}
    rows.sort(key=lambda r: (arch_order[r.arch or r.key], stage_rank.get(r.recipe, 2), r.order, r.key))
    mcols = _metric_columns()
    cols = [Column("architecture", "Model architecture", "text", align="l"), Column("row", "Row", "text", align="l"),
            Column("stage", "Training stage", "text", align="c"), Column("steps", "Training steps", "int", align="c"),
            *mcols]

    def arch_cell(r: EvalRow) -> str:
        return (r.arch or r.label) + (" (+Reward)" if r.trained and r.recipe == "two_stage" else "")

    return Table(
        name="architecture", title="Single-stage against two-stage (+Reward) training, per architecture",
        columns=cols, rows=[[arch_cell(r), r.name, _stage(r), r.steps, *_metric_values(r, mcols)] for r in rows],
        row_keys=[r.key for r in rows], groups=[arch_order[r.arch or r.key] for r in rows], bold_scope="group",
        notes=[_NOTES[0], _NOTES[1], "Best value per column within each architecture in bold (lowest for the parse-failure rate). "
               "— : not measured."],
    )


def ordered_test_sets(rows: Iterable[EvalRow], preferred: Sequence[str] = ()) -> list[str]:
    """The test sets the rows have scores for: ``preferred`` (params' order) first, then the rest."""
    seen = {s for r in rows for s in r.test_sets()}
    return [s for s in preferred if s in seen] + sorted(seen - set(preferred))


def test_set_table(base: Table, rows: Sequence[EvalRow], test_sets: Sequence[str],
                   held_out: Sequence[str] = ()) -> Table:
    """Score per test set for the rows of ``base`` (same order and grouping), with the overall score;
    then, per ``held_out`` set (a drawing style no training saw), its score and node-count accuracy."""
    by_key = {r.key: r for r in rows}
    sel = [by_key[k] for k in base.row_keys]
    held = [(f"{m}.{h}", f"{h} {label} (held out)") for h in held_out
            for m, label in (("score", "score"), ("node_num_acc", "NodeNum Acc"))]
    cols = [Column("setting", base.columns[0].header, "text", align="l"),
            *[Column(f"score.{s}", s, best="max") for s in test_sets], Column("score", "Overall", best="max"),
            Column("score_std", "±std", kind="spread"), *[Column(k, h, best="max") for k, h in held]]
    notes = ["Mean score of each test set's images; Overall is the mean over the test sets."]
    if held_out:
        notes.append(f"Held out ({', '.join(held_out)}): drawings of the same test subjects by a pipeline no "
                     "training set uses; not part of Overall.")
    return Table(
        name=f"{base.name}_test_sets", title="Evaluation Score per test set", columns=cols,
        rows=[[base.rows[i][0] if base.name == "ablation" else f"{base.rows[i][0]} ({r.name})",
               *[r.metric(f"score.{s}") for s in test_sets], r.metric("score"), r.metric("score_std"),
               *[r.metric(k) for k, _ in held]]
              for i, r in enumerate(sel)],
        row_keys=list(base.row_keys), groups=list(base.groups), bold_scope=base.bold_scope,
        notes=notes,
    )
