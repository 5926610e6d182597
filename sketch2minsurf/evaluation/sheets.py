"""The comparison sheet of a row: sketch, true skeleton, predicted skeleton, decoded surface.

One line of four panels per example (the first prediction of every test set, then the second,
as :func:`sketch2minsurf.evaluation.surfaces.decode_row` picks them):

1. the test image the model read (the first image of the dataset's test record, its path
   relative to the dataset folder), titled with the test set and record id;
2. the true skeleton: the record's target description, parsed, and moved into the prediction's
   frame (:func:`sketch2minsurf.frames.to_frame`);
3. the predicted skeleton in the same axes (the truth faint behind it), titled with the score, or
   the parse failure and its reason;
4. the decoded surface (:func:`sketch2minsurf.decoder.preview.render_preview`, a flat-shaded
   orthographic view in the camera frame), titled with its checks, or the decode failure; a
   surface of a repaired skeleton is titled in amber with ``REPAIRED`` and the kinds of change.

Skeletons are drawn in the x-y plane (x right, y up, as in the image): solid edges as full lines,
virtual edges dashed, nodes as circles of their size where they have one; a legend above the
panels says so. The title says what was measured in counts (:func:`decode_summary`: "0 of 30
predictions parsed", not a rate of 0.00 that reads as success). Text is at least
``FONT_PT`` points at ``DPI`` (15 px), and text the model wrote is drawn with its control
characters escaped (:func:`printable`), so a stray ``\x08`` is readable, not a missing glyph.
The figure is drawn with matplotlib's Agg canvas (no pyplot state, no display) and written
atomically.
"""

from __future__ import annotations

import functools
import json
import textwrap
import unicodedata
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..io import atomic_write
from ..skeleton import SOLID, Skeleton

__all__ = ["write_sheet", "sheet_figure", "draw_skeleton", "truth_skeleton", "DatasetTests", "decode_summary", "printable"]

_OK, _BAD, _TRUTH, _PRED = "#1a7f37", "#b71c1c", "#555555", "#1f5fbf"
#: Title colour of a surface decoded from a repaired skeleton: good, but not the model's own.
_REPAIRED = "#b26a00"
#: Reasons are dark text on a pale red box: thin red letters on white are hard to read.
_REASON_TEXT, _REASON_BOX = "#4a0000", "#fde7e7"
#: Every text of the sheet is at least FONT_PT points at DPI dots per inch: 11 pt = 15 px.
DPI, FONT_PT = 100, 11.0
_PANEL_IN = 4.0  # inches per panel: 400 px
_TITLES_IN = 1.0  # inches above each row of panels for their titles


@functools.lru_cache(maxsize=1)
def _font_chars() -> frozenset[int]:
    """The code points matplotlib's default font draws (others would be a missing-glyph box)."""
    from matplotlib import font_manager
    from matplotlib.ft2font import FT2Font

    return frozenset(FT2Font(font_manager.findfont(font_manager.FontProperties())).get_charmap())


def printable(text: object) -> str:
    """``text`` with control and format characters, and characters the font lacks, escaped.

    Model output is drawn as it came; a ``\x03`` or ``\x08`` in it would otherwise be drawn as a
    box (with a matplotlib "Glyph missing" warning), hiding what the model wrote. Newlines and
    tabs become spaces (the sheet wraps the text itself).
    """
    chars = _font_chars()
    out = []
    for c in str(text):
        if c in "\n\t\r":
            out.append(" ")
        elif unicodedata.category(c)[0] == "C" or (ord(c) not in chars and not c.isspace()):
            out.append(c.encode("unicode_escape").decode("ascii"))
        else:
            out.append(c)
    return "".join(out)


def decode_summary(summary: Mapping[str, Any]) -> str:
    """What a row's decoding measured, in counts: ``28 of 30 predictions parsed (12 distinct
    skeletons); of the 28: 27 manifold, 27 watertight, 1 failed to decode``.

    Counts, not rates: a decode-failure rate of 0.00 over nothing parsed reads as success.
    """
    predictions, parsed = int(summary.get("predictions") or 0), int(summary.get("parsed") or 0)
    text = f"{parsed} of {predictions} predictions parsed"
    if not parsed:
        return text + ", nothing to decode"
    distinct = summary.get("distinct")
    text += f" ({distinct} distinct skeleton{'' if distinct == 1 else 's'})"
    rated = int(summary.get("rated", parsed) or 0)
    if not rated:
        return text + ", none decoded (max_skeletons is 0)"
    count = lambda key: round(float(summary.get(key) or 0.0) * rated)  # noqa: E731
    text += f"; of the {rated}{'' if rated == parsed else ' decoded (max_skeletons)'}: {count('manifold_rate')} manifold, " \
            f"{count('watertight_rate')} watertight, {count('decode_failure_rate')} failed to decode"
    if summary.get("repaired"):
        text += f", {summary['repaired']} after a repair"
    return text


class DatasetTests:
    """The test records of a dataset folder, read on demand: ``(test set, id) -> record``."""

    def __init__(self, dataset_dir: str | Path | None) -> None:
        self.dir = Path(dataset_dir) if dataset_dir is not None else None
        self._sets: dict[str, dict[str, dict[str, Any]]] = {}
        self.version: str | None = None
        if self.dir is not None and (self.dir / "card.json").is_file():
            try:
                self.version = json.loads((self.dir / "card.json").read_text(encoding="utf-8")).get("version")
            except (json.JSONDecodeError, AttributeError):
                self.version = None

    def record(self, test_set: str, rid: str) -> dict[str, Any] | None:
        if self.dir is None:
            return None
        if test_set not in self._sets:
            path = self.dir / f"test_{test_set}.jsonl"
            recs: dict[str, dict[str, Any]] = {}
            if path.is_file():
                for line in path.read_text(encoding="utf-8").splitlines():
                    if line.strip():
                        d = json.loads(line)
                        recs[str(d.get("id"))] = d
            self._sets[test_set] = recs
        return self._sets[test_set].get(str(rid))

    def image(self, rec: Mapping[str, Any] | None) -> np.ndarray | None:
        """The record's first image as an RGB array, or None where it cannot be read."""
        from PIL import Image

        if rec is None or not rec.get("images") or self.dir is None:
            return None
        try:
            with Image.open(self.dir / rec["images"][0]) as im:
                im = im.convert("RGB")
                im.thumbnail((300, 300))
                return np.asarray(im)
        except OSError:
            return None


def truth_skeleton(rec: Mapping[str, Any] | None, frame: str | None, version: str | None = None) -> Skeleton | None:
    """The record's target skeleton in ``frame``: a ``skeleton`` key (camera frame) or its description."""
    from ..description import parse
    from ..frames import to_frame

    if rec is None:
        return None
    sk = None
    if isinstance(rec.get("skeleton"), Mapping):
        try:
            sk = Skeleton.from_dict(rec["skeleton"])
        except ValueError:
            sk = None
    if sk is None:
        answer = [m.get("content") for m in rec.get("messages", []) if m.get("role") == "assistant"]
        if not answer:
            return None
        res = parse(answer[-1], version)
        if not res.ok:
            return None
        sk = res.skeleton
    # Moving a description that is already relative into the relative frame changes nothing (its
    # top-left node is the origin), so this is right whichever frame the record was written in.
    return to_frame(sk, frame) if frame in ("camera", "relative") else sk


def draw_skeleton(ax, sk: Skeleton, color: str, alpha: float = 1.0, label_nodes: bool = False) -> None:
    """Skeleton ``sk`` in the x-y plane of ``ax``: solid edges full, virtual dashed, size circles."""
    from matplotlib.patches import Circle

    p = sk.positions
    for (a, b), t in zip(sk.edges.tolist(), sk.edge_types.tolist()):
        ax.plot([p[a, 0], p[b, 0]], [p[a, 1], p[b, 1]], color=color, alpha=alpha, lw=1.6,
                ls="-" if t == SOLID else "--")
    for i, (x, y) in enumerate(p[:, :2]):
        s = sk.sizes[i]
        if np.isfinite(s) and s > 0:
            ax.add_patch(Circle((x, y), s, fill=False, color=color, alpha=0.6 * alpha, lw=0.8))
        if label_nodes:
            ax.annotate(str(i), (x, y), fontsize=FONT_PT, color=color, alpha=alpha)
    ax.scatter(p[:, 0], p[:, 1], s=9, color=color, alpha=alpha, zorder=3)


def _limits(sks: Sequence[Skeleton | None]) -> tuple[tuple[float, float], tuple[float, float]] | None:
    pts = [np.column_stack([s.positions[:, :2] - np.nan_to_num(s.sizes)[:, None],
                            s.positions[:, :2] + np.nan_to_num(s.sizes)[:, None]]).reshape(-1, 2)
           for s in sks if s is not None and s.n_nodes]
    if not pts:
        return None
    allp = np.vstack(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    if not len(allp):
        return None
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    c, half = 0.5 * (lo + hi), 0.55 * max(float((hi - lo).max()), 1e-3)
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


def _wrap(text: str, width: int = 38, lines: int = 3) -> str:
    out = textwrap.wrap(" ".join(printable(text).split()), width) or [""]
    return "\n".join(out[:lines]) + ("..." if len(out) > lines else "")


def _reason(ax, text: str) -> None:
    """A failure's reason in the middle of ``ax``: dark text on a pale red box."""
    ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=FONT_PT, color=_REASON_TEXT, transform=ax.transAxes,
            bbox={"boxstyle": "round,pad=0.4", "facecolor": _REASON_BOX, "edgecolor": _BAD, "linewidth": 1.2})


def _blank(ax, message: str | None = None, color: str = _BAD) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    if message:
        if color == _BAD:
            _reason(ax, _wrap(message, 34, 8))
        else:
            ax.text(0.5, 0.5, _wrap(message, 34, 8), ha="center", va="center", fontsize=FONT_PT, color=color,
                    transform=ax.transAxes)


def _surface_title(res: Mapping[str, Any] | None, status: str) -> tuple[str, str]:
    if status != "ok":
        return "no skeleton to decode", _BAD
    if res is None:
        return "not decoded (max_skeletons)", _TRUTH
    if res.get("error"):
        return _wrap(f"decode failed: {res['error']}"), _BAD
    good = res["edge_manifold"] and res["watertight"]
    yes = lambda b: "yes" if b else "NO"  # noqa: E731
    text = (f"manifold {yes(res['edge_manifold'])}, watertight {yes(res['watertight'])}\n"
            f"genus {res.get('genus')}, {res.get('boundary_loops')} boundary loops")
    if res.get("repaired"):
        acts = sorted({a.get("action", "?") for a in res.get("repair") or []})
        text += "\n" + _wrap(f"REPAIRED ({len(res.get('repair') or [])} changes: {', '.join(acts)})", 38, 2)
    elif res.get("sizes") == "filled":
        text += "\n(sizes filled in)"
    return text, (_REPAIRED if res.get("repaired") else _OK) if good else _BAD


def write_sheet(path: str | Path, lines: Sequence[Mapping[str, Any]], results: Sequence[Mapping[str, Any] | None],
                meshes: Sequence[Any], *, dataset_dir: str | Path | None = None, title: str = "") -> Path:
    """Draw the sheet of ``lines`` (prediction lines) with their decode ``results`` and ``meshes``."""
    fig = sheet_figure(lines, results, meshes, dataset_dir=dataset_dir, title=title)
    return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=DPI))


def sheet_figure(lines: Sequence[Mapping[str, Any]], results: Sequence[Mapping[str, Any] | None],
                 meshes: Sequence[Any], *, dataset_dir: str | Path | None = None, title: str = ""):
    """The matplotlib figure :func:`write_sheet` writes (at ``DPI``)."""
    from matplotlib.figure import Figure

    from ..decoder.preview import render_preview

    tests = DatasetTests(dataset_dir)
    n = max(len(lines), 1)
    # A fixed layout in inches: the title (two lines), the legend and its note, then per row the
    # panel titles (up to four lines) above the 4-inch panels.
    title_in = 0.75 if title else 0.1
    header_in = title_in + 0.9
    height = header_in + n * (_PANEL_IN + _TITLES_IN) + 0.2
    fig = Figure(figsize=(4 * _PANEL_IN, height))
    axes = fig.subplots(n, 4, squeeze=False, gridspec_kw={
        "left": 0.01, "right": 0.99, "bottom": 0.2 / height, "top": 1 - (header_in + _TITLES_IN) / height,
        "hspace": _TITLES_IN / _PANEL_IN, "wspace": 0.06})
    if title:
        fig.suptitle(_wrap(title, 130, 2), fontsize=FONT_PT + 2, y=1 - 0.12 / height, va="top")
    _legend(fig, title_in / height, 0.5 / height)
    if not lines:
        for ax in axes[0]:
            _blank(ax)
        _blank(axes[0][1], "no predictions in this row", _TRUTH)
    for k, (d, res, mesh) in enumerate(zip(lines, results, meshes)):
        a_img, a_true, a_pred, a_surf = axes[k]
        status = str(d.get("status"))
        frame = d.get("frame")
        rec = tests.record(str(d.get("test_set")), str(d.get("id")))
        # 1. sketch
        img = tests.image(rec)
        if img is not None:
            a_img.imshow(img)
            _blank(a_img)
        else:
            _blank(a_img, "image not found" if dataset_dir is not None else "no dataset given", _TRUTH)
        sample = f" #{d.get('sample')}" if d.get("sample") not in (None, 0) else ""
        a_img.set_title(printable(f"test image {d.get('test_set')} / {d.get('id')}{sample}"), fontsize=FONT_PT)
        # 2-3. skeletons in one frame
        truth = truth_skeleton(rec, frame, tests.version)
        pred = None
        if status == "ok" and d.get("skeleton") is not None:
            try:
                pred = Skeleton.from_dict(d["skeleton"])
            except ValueError:
                pred = None
        lim = _limits([truth, pred])
        for ax in (a_true, a_pred):
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if lim is not None:
                ax.set_xlim(*lim[0])
                ax.set_ylim(*lim[1])
        if truth is not None:
            draw_skeleton(a_true, truth, _TRUTH)
            a_true.set_title(f"truth: {truth.n_nodes} nodes, {truth.n_edges} edges\n({frame} frame)", fontsize=FONT_PT)
        else:
            _blank(a_true, "no ground truth record", _TRUTH)
            a_true.set_title("truth", fontsize=FONT_PT)
        score = (d.get("metrics") or {}).get("score")
        if pred is not None:
            if truth is not None:
                draw_skeleton(a_pred, truth, _TRUTH, alpha=0.25)
            draw_skeleton(a_pred, pred, _PRED)
            s = f"score {score:.2f}" if isinstance(score, (int, float)) else "no score"
            a_pred.set_title(f"predicted: {pred.n_nodes} nodes, {pred.n_edges} edges\n{s}", fontsize=FONT_PT)
        else:
            _blank(a_pred)
            text = _wrap(d.get("reason") or status, 34, 5)
            if d.get("text"):  # the start of what the model wrote
                text += "\n\n" + _wrap(f"output: {d['text']}", 34, 5)
            _reason(a_pred, text)
            a_pred.set_title(printable(f"predicted: {status}"), fontsize=FONT_PT, color=_BAD)
        # 4. surface
        text, color = _surface_title(res, status)
        if mesh is not None:
            a_surf.imshow(np.asarray(render_preview(mesh, 300)))
            _blank(a_surf)
            a_surf.set_title(text, fontsize=FONT_PT, color=color)
        elif res is not None and res.get("error"):
            _blank(a_surf, str(res["error"]))  # the whole reason, in the panel
            a_surf.set_title("decode failed", fontsize=FONT_PT, color=_BAD)
        else:
            _blank(a_surf, None)
            a_surf.set_title(text, fontsize=FONT_PT, color=color)
    return fig


def _legend(fig, below: float, gap: float) -> None:
    """What the colours and line styles mean, under the title."""
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color=_TRUTH, lw=2, label="true skeleton"),
        Line2D([], [], color=_PRED, lw=2, label="predicted skeleton"),
        Line2D([], [], color="black", lw=2, ls="-", label="solid edge"),
        Line2D([], [], color="black", lw=2, ls="--", label="virtual edge"),
        Line2D([], [], color="black", marker="o", ls="", markerfacecolor="none", markersize=12, label="node size"),
    ]
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=FONT_PT, frameon=False,
               bbox_to_anchor=(0.5, 1 - below), borderaxespad=0)
    fig.text(0.5, 1 - below - gap,
             "surface titles: green = manifold and watertight, red = failed or not closed, "
             "amber = decoded after a repair of the skeleton", ha="center", va="top", fontsize=FONT_PT)
