"""Progress of the loops a user waits for, readable on a terminal and in a log file.

On a terminal, :func:`progress` is a tqdm bar. When the stream is not a terminal (a log file,
``dvc repro`` piped to one, a Prefect worker), a bar would be one ever-growing line of ``\\r``
updates that ``tail -f`` never shows; there it writes plain lines instead: one when the loop
starts, one every ``every`` steps and one when it ends, each with the count, the rate, the
time spent and the time left::

    pretrain: start, 3000 steps
    pretrain: 300/3000 steps (10%), 2.95 steps/s, 01:41 elapsed, 15:15 left, lm=1.234
    ...
    pretrain: done, 3000/3000 steps in 16:57 (2.95 steps/s)

The lines are counted in steps, not seconds, so that two runs of a stage log the same lines
(``every`` defaults to a tenth of ``total``, rounded up). ``S2MS_PROGRESS=lines`` or ``=bar`` overrides the
choice (``=off`` silences both), e.g. to read the lines on a terminal.

:func:`quiet_library_bars` turns the libraries' own bars off where this module writes lines
(Hugging Face's "Loading weights" bar would be one more ``\r`` line in the log).

The object returned is a tqdm in both cases (iterate it, ``update``, ``set_postfix``,
``close``, use it as a context manager), so tqdm's own rate and time-left estimates are used.
"""

from __future__ import annotations

import io
import os
import sys
from typing import Any, Iterable, TextIO

from tqdm import tqdm

__all__ = ["progress", "LineProgress", "line_mode", "log_line", "quiet_library_bars"]

ENV = "S2MS_PROGRESS"
_LINE = "{desc}: {n_fmt}{total_part} {unit}{percent_part}, {rate_fmt}, {elapsed} elapsed{remaining_part}{postfix}"


def line_mode(file: TextIO | None = None) -> str:
    """``bar``, ``lines`` or ``off`` for a loop writing to ``file`` (default stderr)."""
    choice = os.environ.get(ENV, "").strip().lower()
    if choice in ("bar", "lines", "off"):
        return choice
    if choice:
        raise ValueError(f"{ENV}={choice!r} is not one of bar, lines, off; unset it to choose by the terminal")
    f = file if file is not None else sys.stderr
    try:
        return "bar" if f.isatty() else "lines"
    except (AttributeError, ValueError):  # a closed or file-like stream without isatty
        return "lines"


def quiet_library_bars(file: TextIO | None = None) -> None:
    """Off with the Hugging Face libraries' progress bars unless a bar is shown on ``file``.

    They read ``HF_HUB_DISABLE_PROGRESS_BARS`` when first imported; a library already imported
    is told directly. A value the user set is left as it is.
    """
    if line_mode(file) == "bar":
        return
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
    if os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] != "1":
        return
    if "huggingface_hub" in sys.modules:
        from huggingface_hub.utils import disable_progress_bars

        disable_progress_bars()
    if "transformers" in sys.modules:
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()


def log_line(text: str, file: TextIO | None = None) -> None:
    """One line on ``file`` (default stderr), flushed, so that a log shows it at once."""
    f = file if file is not None else sys.stderr
    print(text, file=f, flush=True)


def _plural(unit: str) -> str:
    return unit if unit.endswith("s") or unit == "it" else unit + "s"


def _speed(rate: float | None, unit: str) -> str:
    if not rate:
        return f"? {_plural(unit)}/s"
    if rate >= 1:
        return f"{rate:.0f} {_plural(unit)}/s" if rate >= 100 else f"{rate:.3g} {_plural(unit)}/s"
    return f"{1 / rate:.3g} s/{unit}"


def _clock(seconds: float | None) -> str:
    return "?" if seconds is None else tqdm.format_interval(seconds)


class LineProgress(tqdm):
    """A tqdm that writes plain lines (start, every ``every`` steps, end) instead of a bar.

    tqdm itself writes into a discarded buffer; this class writes its own lines to ``file``.
    """

    def __init__(self, iterable: Iterable | None = None, *, every: int | None = None, file: TextIO | None = None,
                 **kw: Any):
        self._out = file if file is not None else sys.stderr
        total = kw.get("total")
        if total is None and iterable is not None:
            try:
                total = len(iterable)  # type: ignore[arg-type]
            except (TypeError, AttributeError):
                total = None
        if every is None:
            every = max(1, -(-int(total) // 10)) if total else 100
        if every < 1:
            raise ValueError(f"progress every must be >= 1 steps, got {every}")
        self._every, self._next, self._closed_line = int(every), int(every), False
        # Every step reaches update(), so that the lines fall on exact multiples of `every`.
        kw.update(mininterval=0, miniters=1, file=io.StringIO(), dynamic_ncols=False, leave=True)
        super().__init__(iterable, **kw)
        if not self.disable:
            what = f", {self.total:g} {_plural(self.unit)}" if self.total else ""
            log_line(f"{self.desc or 'progress'}: start{what}", self._out)

    def _message(self) -> str:
        d = self.format_dict
        n, total, elapsed = d["n"], d["total"], d["elapsed"]
        rate = d["rate"] if d["rate"] else (n / elapsed if elapsed else None)
        unit = _plural(self.unit)
        rate_fmt = _speed(rate, self.unit)
        left = (total - n) / rate if (rate and total) else None
        return _LINE.format(
            desc=self.desc or "progress", n_fmt=f"{n:g}", total_part=f"/{total:g}" if total else "", unit=unit,
            percent_part=f" ({100 * n / total:.0f}%)" if total else "", rate_fmt=rate_fmt, elapsed=_clock(elapsed),
            remaining_part=f", {_clock(left)} left" if total else "",
            postfix=f", {d['postfix']}" if d.get("postfix") else "")

    def update(self, n: float | None = 1) -> bool | None:
        shown = super().update(n)
        if not self.disable and self.n >= self._next and not (self.total and self.n >= self.total):
            log_line(self._message(), self._out)
            self._next = (int(self.n) // self._every + 1) * self._every
        return shown

    def close(self) -> None:
        if not self.disable and not self._closed_line:
            self._closed_line = True
            elapsed = self.format_dict["elapsed"]
            rate = self.n / elapsed if elapsed else None
            unit = _plural(self.unit)
            of = f"/{self.total:g}" if self.total else ""
            speed = f" ({_speed(rate, self.unit)})" if rate else ""
            state = "done" if not self.total or self.n >= self.total else "stopped"
            post = self.format_dict.get("postfix")
            log_line(f"{self.desc or 'progress'}: {state}, {self.n:g}{of} {unit} in {_clock(elapsed)}{speed}"
                     f"{', ' + post if post else ''}", self._out)
        super().close()


def progress(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
             disable: bool = False, every: int | None = None, file: TextIO | None = None, leave: bool = True,
             **kw: Any) -> tqdm:
    """A progress bar on a terminal, plain lines elsewhere (module docstring); ``disable`` is silent."""
    mode = "off" if disable else line_mode(file)
    if mode == "lines":
        return LineProgress(iterable, total=total, desc=desc, unit=unit, every=every, file=file, **kw)
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=mode == "off",
                file=file if file is not None else sys.stderr, leave=leave, **kw)
