"""Shared rule of every settings dataclass: a mapping from ``params.yaml`` may only use the
dataclass's own field names, and an unknown key is refused with a message that lists the
allowed ones (STYLE.md: bad values are rejected with the allowed ones named).
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["reject_unknown_keys", "overlay"]


def reject_unknown_keys(cls: type, d: Mapping[str, Any], label: str, error: type[Exception] = ValueError) -> None:
    """Raise ``error("<label> [...]; allowed: ...")`` when ``d`` has keys that are not fields of ``cls``."""
    allowed = cls.__dataclass_fields__  # type: ignore[attr-defined]
    extra = set(d) - set(allowed)
    if extra:
        raise error(f"{label} {sorted(extra)}; allowed: {', '.join(sorted(allowed))}")


def overlay(base: Mapping[str, Any] | None, over: Mapping[str, Any] | None) -> dict[str, Any]:
    """``base`` with ``over``'s keys laid on top, one level deep for sub-sections.

    How a named entry (a ``train_rows`` training, a ``base_models`` model) changes a section:
    ``{"single": {"steps": 12}}`` over ``{"single": {"beta": 0, "steps": 30}}`` keeps the beta.
    """
    out = dict(base or {})
    for k, v in (over or {}).items():
        out[k] = {**out[k], **v} if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out
