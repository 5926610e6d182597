"""Tables to Markdown, LaTeX (booktabs) and grouped bar charts (matplotlib, Agg canvas).

Only formatting happens here; values and bold cells come from :class:`.table.Table`. Numbers
print with three decimals, a missing value as an em dash (``---`` in LaTeX), the score spread
as ``±0.012``. The chart draws a figure on its own Agg canvas, so it never touches pyplot's
global backend.
"""

from __future__ import annotations

import io
from typing import Any, Sequence

from .table import DIGITS, HEADLINE, Table

__all__ = ["format_cell", "markdown_table", "latex_table", "bar_chart_png", "latex_escape", "DASH"]

DASH = "—"
_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    "—": "---", "–": "--", "±": r"$\pm$",
}


def latex_escape(text: str) -> str:
    """``text`` safe inside a LaTeX table cell (one pass, so nothing is escaped twice)."""
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def format_cell(value: Any, kind: str) -> str:
    if value is None:
        return DASH
    if kind == "metric":
        return f"{value:.{DIGITS}f}"
    if kind == "spread":
        return f"±{value:.{DIGITS}f}"
    if kind == "int":
        return str(int(value))
    if kind == "interval":
        low, high = value
        return f"{low:.{DIGITS}f}–{high:.{DIGITS}f}"
    return str(value)


def _cells(table: Table) -> list[list[tuple[str, bool]]]:
    bold = table.bold()
    return [[(format_cell(v, c.kind), b) for v, c, b in zip(row, table.columns, brow)]
            for row, brow in zip(table.rows, bold)]


def markdown_table(table: Table, heading: str | None = "##", notes: bool = True) -> str:
    """A GitHub-flavoured Markdown table, best cells in ``**bold**``."""
    def md(text: str) -> str:
        return text.replace("|", r"\|")

    align = {"l": ":---", "c": ":---:", "r": "---:"}
    lines = [f"{heading} {table.title}", ""] if heading else []
    lines.append("| " + " | ".join(md(c.header) for c in table.columns) + " |")
    lines.append("|" + "|".join(align[c.align] for c in table.columns) + "|")
    for row in _cells(table):
        lines.append("| " + " | ".join(f"**{md(s)}**" if b else md(s) for s, b in row) + " |")
    if notes and table.notes:
        lines += [""] + [f"_{n}_" for n in table.notes]
    return "\n".join(lines) + "\n"


def latex_table(table: Table, caption: str, label: str) -> str:
    """A ``table*`` with a booktabs ``tabular`` (needs ``\\usepackage{booktabs,graphicx}``); a
    ``\\midrule`` between groups."""
    spec = "@{}" + "".join(c.align for c in table.columns) + "@{}"
    out = [
        r"\begin{table*}[htbp]",
        r"    \centering",
        f"    \\caption{{{latex_escape(caption)}}}",
        f"    \\label{{{label}}}",
        r"    \resizebox{\textwidth}{!}{%",
        f"    \\begin{{tabular}}{{{spec}}}",
        r"        \toprule",
        "        " + " & ".join(f"\\textbf{{{latex_escape(c.header)}}}" for c in table.columns) + r" \\",
        r"        \midrule",
    ]
    prev = None
    for g, row in zip(table.groups, _cells(table)):
        if prev is not None and g != prev:
            out.append(r"        \midrule")
        prev = g
        out.append("        " + " & ".join(f"\\textbf{{{latex_escape(s)}}}" if b else latex_escape(s) for s, b in row)
                   + r" \\")
    out += [r"        \bottomrule", r"    \end{tabular}%", r"    }", r"\end{table*}"]
    return "\n".join(out) + "\n"


def bar_chart_png(table: Table, title: str, tick_labels: Sequence[str], dpi: int = 110) -> bytes:
    """Grouped bars of the five headline metrics per row (score with its ±std over test sets)."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    keys = [c.key for c in table.columns]
    n = len(table.rows)
    width = 0.8 / len(HEADLINE)
    x = np.arange(n)
    fig = Figure(figsize=(max(6.0, 0.75 * n + 2.5), 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    std = [row[keys.index("score_std")] for row in table.rows] if "score_std" in keys else [None] * n
    for m, (key, header) in enumerate(HEADLINE):
        vals = [row[keys.index(key)] for row in table.rows]
        heights = [v if v is not None else 0.0 for v in vals]
        yerr = None
        if key == "score" and any(s is not None for s in std):
            yerr = [s or 0.0 for s in std]
        ax.bar(x + (m - (len(HEADLINE) - 1) / 2) * width, heights, width, label=header, yerr=yerr, capsize=2)
    for i in range(1, n):  # separators between groups (architectures)
        if table.groups[i] != table.groups[i - 1]:
            ax.axvline(i - 0.5, color="0.6", lw=0.8, ls="--")
    ax.set_xticks(x, tick_labels, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("mean over test sets")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=len(HEADLINE), fontsize=8,
               frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()
