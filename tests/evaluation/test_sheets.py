"""The comparison sheet reads at a glance: text of at least 14 px, a legend, counts in the title,
reasons in dark text, and model output with control characters escaped (no missing glyphs)."""

from __future__ import annotations

import warnings

import pytest

from sketch2minsurf.evaluation.sheets import DPI, decode_summary, printable, sheet_figure, write_sheet
from sketch2minsurf.skeleton import Skeleton

RING = Skeleton.from_dict({
    "nodes": [{"x": x, "y": y, "z": 0.0, "size": 0.1} for x, y in ((-0.5, 0.5), (0.5, 0.5), (0.5, -0.5), (-0.5, -0.5))],
    "edges": [{"source": a, "target": b, "type": "solid"} for a, b in ((0, 1), (1, 2), (2, 3), (3, 0))],
})
CONTROL = "{\"node_count\": 3\x03, \x08\x08 x\x1b[0m"


def _lines():
    ok = {"test_set": "line", "id": "test-00000", "sample": 0, "text": None, "status": "ok", "reason": None,
          "frame": "camera", "skeleton": RING.to_dict(), "metrics": {"score": 0.8}}
    bad = {"test_set": "sketch", "id": "test-00001\x07", "sample": 0, "text": CONTROL, "status": "parse_failed",
           "reason": "no JSON object in the text: \x03", "frame": "camera", "skeleton": None, "metrics": {}}
    return [ok, bad], [{"edge_manifold": True, "watertight": True, "genus": 1, "boundary_loops": 0, "error": None}, None]


def _texts(fig):
    from matplotlib.text import Text

    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


def test_control_characters_are_escaped_not_drawn_as_missing_glyphs(tmp_path):
    from matplotlib.figure import Figure

    assert printable("a\x03b\x08c\nd") == "a\\x03b\\x08c d"
    assert printable("Größe 3 ≥ 2") == "Größe 3 ≥ 2"  # what the font draws stays as it is
    # The check can fail: the raw text does warn.
    raw = Figure()
    raw.text(0.5, 0.5, CONTROL)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        raw.savefig(tmp_path / "raw.png")
    assert any("missing from font" in str(w.message) for w in got)
    lines, results = _lines()
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        write_sheet(tmp_path / "sheet.png", lines, results, [None, None], title="r1: \x08 title")
    assert not [str(w.message) for w in got if "missing from font" in str(w.message)]
    drawn = " ".join(t.get_text() for t in _texts(sheet_figure(lines, results, [None, None])))
    assert "\\x03" in drawn and "\\x08" in drawn and "\x03" not in drawn and "\x08" not in drawn


def test_every_text_is_at_least_14_px_with_a_legend_and_readable_reasons():
    lines, results = _lines()
    fig = sheet_figure(lines, results, [None, None], title="r1: " + decode_summary({"predictions": 2, "parsed": 1, "distinct": 1}))
    texts = _texts(fig)
    small = [(t.get_text(), t.get_fontsize() * DPI / 72) for t in texts if t.get_fontsize() * DPI / 72 < 14]
    assert not small
    drawn = [t.get_text() for t in texts]
    assert {"true skeleton", "predicted skeleton", "solid edge", "virtual edge", "node size"} <= set(drawn)
    assert "r1: 1 of 2 predictions parsed (1 distinct skeleton); of the 1: 0 manifold, 0 watertight, " \
           "0 failed to decode" in drawn
    reason = next(t for t in texts if t.get_text().startswith("no JSON object"))
    box = reason.get_bbox_patch()
    assert box is not None and reason.get_color() == "#4a0000"


@pytest.mark.parametrize("summary, says", [
    ({"predictions": 30, "parsed": 0, "distinct": 0, "rated": 0, "decode_failure_rate": 0.0}, "0 of 30 predictions parsed, nothing to decode"),
    ({"predictions": 30, "parsed": 28, "distinct": 12, "rated": 28, "manifold_rate": 27 / 28, "watertight_rate": 26 / 28,
      "decode_failure_rate": 1 / 28, "repaired": 2},
     "28 of 30 predictions parsed (12 distinct skeletons); of the 28: 27 manifold, 26 watertight, 1 failed to decode, "
     "2 after a repair"),
    ({"predictions": 30, "parsed": 28, "distinct": 12, "rated": 10, "manifold_rate": 1.0, "watertight_rate": 1.0,
      "decode_failure_rate": 0.0}, "of the 10 decoded (max_skeletons): 10 manifold"),
])
def test_the_title_says_what_was_measured_in_counts(summary, says):
    assert says in decode_summary(summary)
