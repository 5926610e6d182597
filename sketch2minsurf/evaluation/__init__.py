"""Evaluation of the table rows: batched generation, scoring on the test sets, baselines, MLflow.

Names load on first use (PEP 562), so importing the package (or a sibling module such as the
surface decoding of predictions) imports neither torch nor transformers.
"""

from importlib import import_module
from typing import Any

_LAZY = {
    "EvaluateParams": "params", "RowParams": "params", "BaselineParams": "params",
    "load_row": "params", "load_baseline": "params",
    "generate_texts": "generate", "load_model": "generate", "load_training": "generate",
    "evaluate_row": "evaluate", "evaluate_baseline": "evaluate",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_LAZY)
