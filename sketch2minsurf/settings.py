"""Shared rule of every settings dataclass: a mapping from ``params.yaml`` may only use the
dataclass's own field names, and an unknown key is refused with a message that lists the
allowed ones (STYLE.md: bad values are rejected with the allowed ones named).
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping

__all__ = ["reject_unknown_keys", "from_mapping", "overlay", "read_params", "load_section"]


def reject_unknown_keys(cls: type, d: Mapping[str, Any], label: str, error: type[Exception] = ValueError) -> None:
    """Raise ``error("<label> [...]; allowed: ...")`` when ``d`` has keys that are not fields of ``cls``."""
    allowed = cls.__dataclass_fields__  # type: ignore[attr-defined]
    extra = set(d) - set(allowed)
    if extra:
        raise error(f"{label} {sorted(extra)}; allowed: {', '.join(sorted(allowed))}")


def from_mapping(cls, d: Mapping[str, Any] | None, where: str):
    """Build the frozen dataclass ``cls`` from ``d``, naming ``where`` and the allowed keys on error."""
    d = dict(d or {})
    names = [f.name for f in fields(cls)]
    extra = sorted(set(d) - set(names))
    if extra:
        raise ValueError(f"params {where}: unknown key(s) {extra}; allowed: {', '.join(names)}")
    try:
        return cls(**d)
    except TypeError as e:
        raise ValueError(f"params {where}: {e}") from e


def overlay(base: Mapping[str, Any] | None, over: Mapping[str, Any] | None) -> dict[str, Any]:
    """``base`` with ``over`` merged in: mappings merge key by key at every depth, anything else
    (a number, a list, ``null``) replaces.

    The one merge rule of the project's settings: how a named entry (a ``train_rows`` training,
    a ``base_models`` model) changes its section, and how a profile changes ``params.yaml``.
    ``{"single": {"steps": 12}}`` over ``{"single": {"beta": 0, "steps": 30}}`` keeps the beta.
    Neither input is modified.
    """
    out = dict(base or {})
    for k, v in (over or {}).items():
        out[k] = overlay(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def read_params(path: str | Path, *required: str) -> dict[str, Any]:
    """The whole params file, with each of the ``required`` top-level sections present.

    A missing file, a YAML syntax error, a file that is not a mapping or a missing section
    raises :class:`ValueError` naming the file and the fix (a stage's ``run_stage`` prints it as one line).
    """
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: no such params file; pass --params PATH") from None
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise ValueError(f"{p}: not valid YAML{at}; fix the file (compare with the project's params.yaml)") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ValueError(f"{p}: the params file must be a mapping of sections, got {type(data).__name__}")
    for section in required:
        if section not in data:
            raise ValueError(f"{p}: no '{section}' section; add one (see the project's params.yaml)")
    return data


def load_section(path: str | Path, section: str) -> dict[str, Any]:
    """One top-level section of a params file (empty when the section is empty)."""
    return read_params(path, section)[section] or {}
