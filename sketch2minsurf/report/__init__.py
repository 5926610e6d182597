"""The study's tables rebuilt from the MLflow store alone (docs/evaluation-contract.md).

``store`` reads the ACTIVE evaluation runs (one per row, in ``s2ms.order``), ``table`` turns them
into the ablation and architecture tables as data, ``render`` writes Markdown, LaTeX and bar
charts, ``build`` ties them together (:func:`build_report`, :func:`publish_markdown` for the
Prefect artifact), ``files`` reads the same rows from the pipeline's DVC metrics files (the
check that the store holds what DVC tracks), ``cli`` is ``s2ms table``. Names load on first
use, so importing the package loads neither MLflow nor matplotlib.
"""

from __future__ import annotations

from sketch2minsurf._lazy import lazy_getattr

_NAMES = {
    "read_rows": "store", "EvalRow": "store", "StoreRead": "store",
    "ablation_table": "table", "architecture_table": "table", "test_set_table": "table", "Table": "table",
    "markdown_table": "render", "latex_table": "render", "bar_chart_png": "render",
    "ReportSettings": "build", "report_settings": "build", "build_report": "build", "publish_markdown": "build", "report_notes": "build",
    "rows_from_files": "files", "pipeline_files": "files",
}
__all__ = sorted(_NAMES)


__getattr__ = lazy_getattr(__name__, _NAMES)
