"""Evaluation of the table rows: batched generation, scoring on the test sets, baselines, MLflow.

Names load on first use (PEP 562), so importing the package (or a sibling module such as the
surface decoding of predictions) imports neither torch nor transformers.
"""

from sketch2minsurf._lazy import lazy_getattr

_LAZY = {
    "EvaluateParams": "params", "RowParams": "params", "BaselineParams": "params",
    "load_row": "params", "load_baseline": "params",
    "generate_texts": "generate", "load_model": "generate", "load_training": "generate",
    "evaluate_row": "evaluate", "evaluate_baseline": "evaluate",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = sorted(_LAZY)
