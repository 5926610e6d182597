"""Progress output: plain lines (no \\r) when the stream is a file, a tqdm bar on a terminal."""

from __future__ import annotations

import io
import re

import pytest

from sketch2minsurf.progress import LineProgress, line_mode, progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_file_gets_a_start_line_a_line_every_tenth_and_an_end_line(monkeypatch):
    monkeypatch.delenv("S2MS_PROGRESS", raising=False)
    out = io.StringIO()
    bar = progress(range(25), desc="pretrain", unit="step", file=out)
    assert isinstance(bar, LineProgress)
    for i in bar:
        if i == 10:
            bar.set_postfix(lm="1.250")
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[0] == "pretrain: start, 25 steps"
    # every ceil(25 / 10) = 3 steps: 3, 6, ..., 24; then the end line
    assert [int(re.match(r"pretrain: (\d+)/25 steps", s).group(1)) for s in lines[1:-1]] == list(range(3, 25, 3))
    assert re.fullmatch(r"pretrain: 12/25 steps \(48%\), [\d.]+ steps/s, 00:00 elapsed, 00:00 left, lm=1.250", lines[4])
    assert re.fullmatch(r"pretrain: done, 25/25 steps in 00:00 \([\d.]+ steps/s\), lm=1.250", lines[-1])


def test_updates_in_batches_and_a_loop_left_early(monkeypatch):
    monkeypatch.delenv("S2MS_PROGRESS", raising=False)
    out = io.StringIO()
    with progress(total=7, desc="generate", unit="sample", file=out, every=3) as bar:
        bar.update(2)
        bar.update(2)  # 4: past 3
        bar.update(2)  # 6: the multiple itself
    lines = out.getvalue().splitlines()
    assert [s.split(",")[0] for s in lines] == ["generate: start", "generate: 4/7 samples (57%)",
                                                "generate: 6/7 samples (86%)", "generate: stopped"]
    assert lines[-1].startswith("generate: stopped, 6/7 samples in ")


def test_the_terminal_gets_a_bar_and_the_setting_overrides(monkeypatch):
    monkeypatch.delenv("S2MS_PROGRESS", raising=False)
    tty = _Tty()
    assert line_mode(tty) == "bar" and line_mode(io.StringIO()) == "lines"
    bar = progress(range(3), desc="renders", file=tty)
    assert not isinstance(bar, LineProgress)
    list(bar)
    assert "\r" in tty.getvalue()
    monkeypatch.setenv("S2MS_PROGRESS", "lines")
    assert isinstance(progress(range(3), file=tty), LineProgress)
    monkeypatch.setenv("S2MS_PROGRESS", "off")
    out = io.StringIO()
    list(progress(range(3), file=out))
    assert out.getvalue() == ""
    monkeypatch.setenv("S2MS_PROGRESS", "fancy")
    with pytest.raises(ValueError, match="S2MS_PROGRESS='fancy' is not one of bar, lines, off"):
        progress(range(3), file=out)


def test_disabled_writes_nothing(monkeypatch):
    monkeypatch.delenv("S2MS_PROGRESS", raising=False)
    out = io.StringIO()
    assert list(progress(range(4), desc="x", disable=True, file=out)) == [0, 1, 2, 3]
    assert out.getvalue() == ""


def test_library_bars_are_off_where_lines_are_written(monkeypatch):
    import os

    from huggingface_hub.utils import enable_progress_bars
    from transformers.utils import logging as hf_logging

    from sketch2minsurf.progress import quiet_library_bars

    monkeypatch.delenv("S2MS_PROGRESS", raising=False)
    monkeypatch.setenv("HF_HUB_DISABLE_PROGRESS_BARS", "")
    monkeypatch.delenv("HF_HUB_DISABLE_PROGRESS_BARS")  # restored as it was after the test
    hf_logging.enable_progress_bar()  # as a fresh process has them (a stage run in this one may not)
    enable_progress_bars()
    try:
        quiet_library_bars(_Tty())
        assert "HF_HUB_DISABLE_PROGRESS_BARS" not in os.environ and hf_logging.is_progress_bar_enabled()
        quiet_library_bars(io.StringIO())
        assert os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] == "1" and not hf_logging.is_progress_bar_enabled()
    finally:
        os.environ.pop("HF_HUB_DISABLE_PROGRESS_BARS", None)
        hf_logging.enable_progress_bar()
        enable_progress_bars()
