"""Descriptions: the one-line JSON a model reads and writes (docs/descriptions.md).

:func:`describe` serialises a camera-frame :class:`~sketch2minsurf.skeleton.Skeleton` into the
description of a dataset version (``v1`` .. ``v4``): which keys, which frame, numbers rounded to
two decimals, keys in the fixed order ``node_count``, ``adjacency``, ``x``, ``y``, ``z``,
``size``. The adjacency matrix codes edge *types* only (0 none, 1 solid, 2 virtual), so virtual
edges parsed back from a description carry the default operator ``link``.

:func:`parse` is total: whatever text (or bytes) it is given, it returns a :class:`ParseResult`
whose ``status`` is ``ok`` (with a valid skeleton), ``parse_failed`` (no usable description) or
``invalid`` (a description whose skeleton breaks a rule of docs/skeleton.md), each failure with a
one-line reason. It never raises.
"""

from __future__ import annotations

import json
from functools import lru_cache
from itertools import chain
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

try:  # orjson is a dependency; the stdlib path stays exact without it
    import orjson as _orjson
except ImportError:  # pragma: no cover
    _orjson = None

from .frames import to_frame
from .skeleton import MAX_COORD, MAX_NODES, Skeleton, SkeletonError, _short, bound_error

__all__ = [
    "VersionSpec",
    "VERSIONS",
    "get_version",
    "describe",
    "description_dict",
    "reorder_description",
    "ParseResult",
    "parse",
    "MAX_NODES",
    "MAX_TEXT",
    "MAX_REASON",
]


@dataclass(frozen=True)
class VersionSpec:
    """What a dataset version encodes (docs/descriptions.md, the four versions)."""

    name: str
    prompt: str  # name of the prompt in sketch2minsurf.prompts
    frame: str  # "relative" or "camera"
    node_count: bool  # description starts with node_count
    sizes: bool  # description ends with size
    # Which images a version shows is a dataset setting (params.yaml, dataset.versions), not a
    # property of the description, so it is not repeated here.


VERSIONS: dict[str, VersionSpec] = {
    "v1": VersionSpec("v1", "TextSimple", "relative", False, False),
    "v2": VersionSpec("v2", "TextExact", "relative", True, False),
    "v3": VersionSpec("v3", "TextDetailed", "camera", True, True),
    "v4": VersionSpec("v4", "TextDetailed", "camera", True, True),
}

# Descriptions with more nodes than MAX_NODES (sketch2minsurf.skeleton) are refused; the domain
# has 3 to 16.
#: Texts longer than this (in characters) are refused before any JSON parsing.
MAX_TEXT = 2_000_000
#: Failure reasons are cut to this many characters (a key of a million characters is not echoed).
MAX_REASON = 200
# How many '{' positions parse() tries before giving up; bounds the work on adversarial text.
_MAX_CANDIDATES = 32
_chain = chain.from_iterable
# ufunc reductions called directly (the ndarray methods wrap them in Python)
_min = np.minimum.reduce
_max = np.maximum.reduce
_KEYS = ("node_count", "adjacency", "x", "y", "z", "size")
_KEY_SET = frozenset(_KEYS)
_XYZ = frozenset(("x", "y", "z"))


def get_version(version: str) -> VersionSpec:
    try:
        return VERSIONS[version]
    except (KeyError, TypeError):
        raise ValueError(f"unknown dataset version {version!r} (allowed: {', '.join(VERSIONS)})") from None


def _rounded(a: np.ndarray) -> list[float]:
    # + 0.0 turns the -0.0 that rounding leaves behind into 0.0.
    return (np.round(a, 2) + 0.0).tolist()


def description_dict(skeleton: Skeleton, version: str) -> dict[str, Any]:
    """The description of ``skeleton`` (camera frame) for ``version`` as an ordered dict."""
    spec = get_version(version)
    if spec.sizes and not skeleton.has_sizes:
        i = int(np.flatnonzero(np.isnan(skeleton.sizes))[0])
        raise SkeletonError(f"version {version} encodes sizes but node {i} has none; give every node a size")
    s = to_frame(skeleton, spec.frame)
    out: dict[str, Any] = {}
    if spec.node_count:
        out["node_count"] = s.n_nodes
    out["adjacency"] = s.adjacency.tolist()
    out["x"] = _rounded(s.positions[:, 0])
    out["y"] = _rounded(s.positions[:, 1])
    out["z"] = _rounded(s.positions[:, 2])
    if spec.sizes:
        out["size"] = _rounded(s.sizes)
    return out


def describe(skeleton: Skeleton, version: str) -> str:
    """One line of JSON: the description of a camera-frame skeleton for ``version``."""
    return json.dumps(description_dict(skeleton, version), separators=(",", ":"))


def reorder_description(text: str, order: Sequence[int]) -> str:
    """The one-line description ``text`` with its nodes renumbered: new node ``k`` is old node
    ``order[k]`` in every per-node list (``x``, ``y``, ``z``, ``size``) and in the adjacency's rows
    and columns; the other keys and the key order stay. The same skeleton, listed in another order."""
    obj = json.loads(text)
    order = [int(k) for k in order]
    n = len(obj["x"])
    if sorted(order) != list(range(n)):
        raise ValueError(f"order must be a permutation of 0..{n - 1}, got {order}")
    for key in ("x", "y", "z", "size"):
        if key in obj:
            obj[key] = [obj[key][k] for k in order]
    if "adjacency" in obj:
        obj["adjacency"] = [[obj["adjacency"][i][j] for j in order] for i in order]
    return json.dumps(obj, separators=(",", ":"))


# ------------------------------------------------------------------------------- parsing
@dataclass(frozen=True, slots=True)
class ParseResult:
    """Outcome of :func:`parse`: ``status`` is ``ok``, ``parse_failed`` or ``invalid``."""

    status: str
    skeleton: Skeleton | None = None
    reason: str | None = None
    frame: str = "camera"

    def __post_init__(self) -> None:
        if self.reason is not None and (len(self.reason) > MAX_REASON or "\n" in self.reason):
            object.__setattr__(self, "reason", _bounded_reason(self.reason))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def label(self) -> str:
        """``ok``, ``parse_failed: <reason>`` or ``invalid: <reason>``."""
        return self.status if self.ok else f"{self.status}: {self.reason}"


def _bounded_reason(reason: str) -> str:
    """One line of at most :data:`MAX_REASON` characters, an ellipsis marking a cut."""
    one = " ".join(reason.split())
    return one if len(one) <= MAX_REASON else one[: MAX_REASON - 1] + "\u2026"


class _Reject(Exception):
    """Internal: the text cannot be a description; the message is the reason."""


def _no_constants(name: str) -> float:
    raise _Reject(f"non-finite number {name}")


def _no_repeats(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise _Reject(f"repeated key {k!r}")
            seen.add(k)
    return d


_DECODER = json.JSONDecoder(parse_constant=_no_constants, object_pairs_hook=_no_repeats)


def _fast_object(text: str) -> dict[str, Any] | None:
    """orjson fast path for the common case: the text is one JSON object and nothing else.

    orjson keeps the last of repeated keys and says nothing, so the path is taken only when the
    text has exactly two quotes per key returned, and never when it holds a backslash (an
    escaped key could hide a repeat). ``None`` sends the caller to the exact path, which also
    words the reasons.
    """
    if _orjson is None or "\\" in text:
        return None
    t = text.strip()
    if not (t.startswith("{") and t.endswith("}")):
        return None
    try:
        obj = _orjson.loads(t)
    except _orjson.JSONDecodeError:
        return None
    if not isinstance(obj, dict) or "adjacency" not in obj:
        return None
    # A description holds no strings but its keys: with no backslash, 2 quotes per distinct key
    # returned means there were no other strings, so no key was repeated.
    if t.count('"') != 2 * len(obj):
        return None
    return obj


def _first_object(text: str) -> dict[str, Any]:
    """The first JSON object in ``text`` that has an ``adjacency`` key (text around it is fine)."""
    fast = _fast_object(text)
    if fast is not None:
        return fast
    return _scan_objects(text)


def _scan_objects(text: str) -> dict[str, Any]:
    """:func:`_first_object` without the orjson fast path: the exact decoder, '{' by '{'."""
    start = text.find("{")
    if start < 0:
        raise _Reject("no JSON object in the text")
    first_error: str | None = None
    found_other = False
    for _ in range(_MAX_CANDIDATES):
        try:
            obj, end = _DECODER.raw_decode(text, start)
        except _Reject as e:
            first_error = first_error or str(e)
            end = start + 1
        except json.JSONDecodeError as e:
            if first_error is None:
                what = "truncated JSON" if e.pos >= len(text) else "malformed JSON"
                first_error = f"{what}: {e.msg} at character {e.pos}"
            end = start + 1
        except RecursionError:
            first_error = first_error or "malformed JSON: nested too deeply"
            end = start + 1
        except ValueError as e:  # Python's own limit on the digits of an integer
            first_error = first_error or (
                "malformed JSON: an integer with too many digits (at most 4300)" if "digits" in str(e)
                else "malformed JSON: a value Python cannot read")
            end = start + 1
        else:
            if isinstance(obj, dict) and "adjacency" in obj:
                return obj
            found_other = True
        start = text.find("{", end)
        if start < 0:
            break
    if first_error is not None:
        raise _Reject(first_error)
    raise _Reject("no JSON object with an 'adjacency' key" if found_other else "no JSON object in the text")


@lru_cache(maxsize=MAX_NODES + 1)
def _upper_indices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row and column indices of the strict upper triangle, the same as (k, 2) pairs, and as
    indices into the row-major flattened n x n matrix."""
    iu, ju = np.triu_indices(n, 1)
    pairs = np.stack([iu, ju], axis=1)
    flat = iu * n + ju
    for a in (iu, ju, pairs, flat):
        a.flags.writeable = False
    return iu, ju, pairs, flat


@lru_cache(maxsize=MAX_NODES + 1)
def _matrix_template(n: int) -> tuple[bytes, np.ndarray]:
    """How an n x n matrix of one-digit entries looks in a compact description, each digit
    written as ``0`` (``[[0,0],[0,0]]`` for n = 2), and where in it the digits of the strict
    upper triangle are, row by row: entry (i, j) is at 2 + i (2n + 2) + 2j."""
    row = b"[" + b",".join([b"0"] * n) + b"]"
    iu, ju, _, _ = _upper_indices(n)
    at = 2 + iu * (2 * n + 2) + 2 * ju
    at.flags.writeable = False
    return b"[" + b",".join([row] * n) + b"]", at


# bytes.translate tables: every entry digit 0, 1, 2 -> "0" (to compare with the template), and
# "0", "1", "2" -> codes 0, 1, 2.
_AS_TEMPLATE = bytes.maketrans(b"12", b"00")
_AS_CODES = bytes.maketrans(b"012", b"\x00\x01\x02")
_ADJ_KEY = '"adjacency":[['


def _compact_description(text: str) -> tuple[dict[str, Any], int, np.ndarray] | None:
    """Fastest path, for a description written as :func:`describe` writes it: the object with
    its adjacency matrix read straight from the text, as ``(obj, n, upper)``, or None.

    The matrix starts at ``"adjacency":[[``, and n follows from the length of its first row.
    When every entry is the single digit 0, 1 or 2 with no spaces, its bytes match
    :func:`_matrix_template` once the digits are blanked, so it is a complete n x n JSON
    array whose digits sit where the template says: one translation and one gather convert
    them, instead of n^2 Python ints.
    orjson then reads the rest of the text with the matrix replaced by ``0`` (a valid JSON
    value in its place); in ``obj``, ``"adjacency"`` maps to that 0, and ``upper`` is the
    strict upper triangle. The guards of :func:`_fast_object` apply to the whole text: no
    backslash, and two quotes per key, so the text holds no strings but the object's keys,
    ``"adjacency"`` is one of them and is not repeated. Any other spelling (spaces, other
    numbers, nested lists, text around the object) returns None for the general paths.
    """
    if _orjson is None or "\\" in text:
        return None
    t = text.strip()
    if not (t.startswith("{") and t.endswith("}")):
        return None
    k = t.find(_ADJ_KEY)
    if k < 0:
        return None
    start = k + len(_ADJ_KEY) - 2
    n = (t.find("]", start) - start - 1) // 2  # the first row is "[d,d,...,d]", 2n + 1 long
    if not 0 < n <= MAX_NODES:
        return None
    template, at = _matrix_template(n)
    end = start + len(template)
    raw = t[start:end]
    if not raw.isascii():
        return None
    b = raw.encode("ascii")
    if b.translate(_AS_TEMPLATE) != template:
        return None
    rest = t[:start] + "0" + t[end:]
    try:
        obj = _orjson.loads(rest)
    except _orjson.JSONDecodeError:
        return None
    if not isinstance(obj, dict) or rest.count('"') != 2 * len(obj):  # the matrix has no quote
        return None
    return obj, n, np.frombuffer(b.translate(_AS_CODES), dtype=np.uint8).take(at)


def _entries(v: list[Any], key: str, allow_null: bool) -> np.ndarray:
    """Entry by entry, for a list numpy cannot convert whole: our own words for each problem.
    An integer too large for a float is beyond :data:`MAX_COORD` (the skeleton is invalid)."""
    out = np.empty(len(v))
    for i, s in enumerate(v):
        if s is None and allow_null:
            out[i] = np.nan
        elif isinstance(s, (int, float)) and not isinstance(s, bool):
            try:
                out[i] = s
            except OverflowError:
                raise bound_error(i, key, s) from None
        else:
            what = "a number or null" if allow_null else "a number"
            got = "true/false" if isinstance(s, bool) else type(s).__name__
            raise _Reject(f"{key}[{i}] must be {what} (got {got})")
    return out


def _vector(obj: dict[str, Any], key: str, n: int) -> np.ndarray:
    v = obj[key]
    if not isinstance(v, list):
        raise _Reject(f"{key} must be a list of {n} numbers")
    if len(v) != n:
        raise _Reject(f"{key} has {len(v)} entries for {n} nodes")
    return _entries(v, key, False)


def _sizes(obj: dict[str, Any], n: int) -> np.ndarray | None:
    v = obj["size"]
    if v is None:
        return None
    if not isinstance(v, list):
        raise _Reject(f"size must be a list of {n} numbers")
    if len(v) != n:
        raise _Reject(f"size has {len(v)} entries for {n} nodes")
    # nulls may be mixed in: a missing size is allowed in a prediction
    out = _entries(v, "size", True)
    return None if np.isnan(out).all() else out


def _no_bools(obj: dict[str, Any]) -> None:
    """JSON's true and false are not numbers here (Python would read them as 1 and 0)."""
    for key in _KEYS:
        v = obj.get(key)
        if isinstance(v, bool):
            raise _Reject(f"{key} must be {'an integer' if key == 'node_count' else 'a list'}, not true/false")
        if isinstance(v, list):
            rows = v if key == "adjacency" else (v,)
            for row in rows:
                if isinstance(row, list) and any(type(e) is bool for e in row):
                    what = "0, 1 or 2" if key == "adjacency" else "numbers"
                    raise _Reject(f"{key} entries must be {what}, not true/false")


def _from_object(obj: dict[str, Any], frame: str, text: str,
                 compact: tuple[int, np.ndarray] | None = None) -> ParseResult:
    """The skeleton of a parsed description read from ``text``. ``compact``: ``(n, upper)``
    of a matrix that :func:`_compact_description` read from the text (``obj["adjacency"]``
    is then a stand-in).

    Every path (compact, orjson, exact) ends here, so they share one rule set: true/false
    is no number, ``node_count`` is an integer, every number is read as a float and a
    coordinate or size beyond :data:`MAX_COORD` (an integer too large for a float included)
    makes the skeleton invalid."""
    keys = obj.keys()
    if not keys <= _KEY_SET:
        unknown = [k for k in obj if k not in _KEY_SET]
        key = unknown[0] if len(unknown[0]) <= 40 else unknown[0][:40] + "\u2026"
        raise _Reject(f"unknown key {key!r} (allowed: {', '.join(_KEYS)})")
    if not _XYZ <= keys:
        missing = [k for k in ("x", "y", "z") if k not in obj]
        raise _Reject(f"missing key {missing[0]!r}")
    if "true" in text or "false" in text:  # only then can a value be a bool: look closer
        _no_bools(obj)
    if compact is not None:
        n, upper = compact
        iu, ju, pairs, flat_upper = _upper_indices(n)
    else:
        adj_in = obj["adjacency"]
        if not isinstance(adj_in, list) or not adj_in:
            raise _Reject("adjacency must be a non-empty N x N matrix")
        n = len(adj_in)
        if n > MAX_NODES:
            raise _Reject(f"too many nodes ({n}; at most {MAX_NODES})")
        iu, ju, pairs, flat_upper = _upper_indices(n)
        upper = None
    # Fast path: ``bytes`` accepts only ints in 0..255 and is several times quicker than
    # np.array on nested lists; when every byte is 0, 1 or 2 (diagonal included) every entry
    # is valid. Anything else takes the general path below, which also words the reason.
    if upper is None:
        try:
            if set(map(len, adj_in)) == {n}:  # a row that is no list fails in bytes() below
                flat = bytes(_chain(adj_in))
                if not flat.translate(None, b"\x00\x01\x02"):  # nothing left once 0, 1, 2 go
                    upper = np.frombuffer(flat, dtype=np.uint8).take(flat_upper)
        except (TypeError, ValueError):
            upper = None
    if upper is None:
        try:
            adj = np.array(adj_in)
        except ValueError:
            raise _Reject("adjacency rows have unequal lengths or are not lists of numbers") from None
        if adj.shape != (n, n):
            raise _Reject(f"adjacency must be {n} x {n}, got shape {adj.shape}")
        if adj.dtype.kind == "O" and all(type(v) in (int, float) for row in adj_in for v in row):
            # an integer beyond 64 bits: read it as a float, as orjson does (the diagonal is
            # ignored whatever number it holds; off it, such a number is no 0, 1 or 2)
            try:
                adj = np.array(adj_in, dtype=np.float64)
            except OverflowError:
                raise _Reject("adjacency entries must be 0, 1 or 2 (found a number too large for a float)") from None
        if adj.dtype.kind not in "biuf":
            raise _Reject("adjacency entries must be 0, 1 or 2")
        # Every off-diagonal entry must be 0, 1 or 2; the diagonal is ignored.
        upper, lower = adj[iu, ju], adj[ju, iu]
        good = bool(((upper == 0) | (upper == 1) | (upper == 2)).all()
                    and ((lower == 0) | (lower == 1) | (lower == 2)).all())
        if not good:
            raise _Reject("adjacency entries must be 0, 1 or 2 (found another value off the diagonal)")
    if "node_count" in obj:
        nc = obj["node_count"]
        if type(nc) is not int:
            raise _Reject(f"node_count must be an integer (got {_short(nc)})")
        if nc != n:
            raise _Reject(f"node_count {_short(nc)} disagrees with the {n} x {n} adjacency matrix")
    # One conversion for all coordinates (and the sizes, when they are plain numbers): from
    # one flat list when every column is a list of n scalars (numpy finds the shape of a flat
    # list faster than of a nested one, and picks the same dtype), else from the nested lists.
    cols = [obj["x"], obj["y"], obj["z"]]
    has_size = "size" in obj and obj["size"] is not None
    if has_size:
        cols.append(obj["size"])
    k = len(cols)
    table = None
    if all(type(c) is list and len(c) == n for c in cols):
        try:
            flat = np.array(list(_chain(cols)))
        except (ValueError, TypeError, OverflowError):
            flat = None
        if flat is not None and flat.shape == (k * n,) and flat.dtype.kind in "if":
            table = flat.astype(np.float64, copy=False).reshape(k, n)
    if table is None:
        try:
            table = np.array(cols)
        except ValueError:  # ragged: the per-key checks below say which one
            table = None
        if table is not None and table.shape == (k, n) and table.dtype.kind in "if":
            table = table.astype(np.float64)
        else:
            table = None
    checked = False
    if table is not None:
        pos = table[:3].T.copy()  # (n, 3), C order
        sizes = table[3] if has_size else None
        # The node rules in one go; a failure is worded by the skeleton's own checks. Both
        # extremes within the bound means finite and bounded entries (nan compares False).
        # The sizes are plain numbers here.
        checked = (-MAX_COORD <= float(_min(table, axis=None)) and float(_max(table, axis=None)) <= MAX_COORD
                   and (sizes is None or min(cols[3]) >= 0))
    else:
        pos = np.stack([_vector(obj, "x", n), _vector(obj, "y", n), _vector(obj, "z", n)], axis=1)
        sizes = _sizes(obj, n) if has_size else None
    nz = upper.nonzero()[0]  # the upper triangle is authoritative
    types = upper.take(nz)
    try:
        skel = Skeleton._from_matrix_parts(pos, sizes, pairs.take(nz, axis=0),
                                           types.view(np.int8) if types.dtype == np.uint8 else types,
                                           nodes_checked=checked)
    except SkeletonError as e:
        return ParseResult("invalid", None, str(e), frame)
    return ParseResult("ok", skel, None, frame)


def parse(text: Any, version: str | None = None) -> ParseResult:
    """Parse model output into a skeleton; never raises.

    ``version`` (``v1`` .. ``v4``) only sets the frame the coordinates are read in (recorded in
    :attr:`ParseResult.frame`); keys the version does not write (``node_count``, ``size``) are
    still accepted and checked. Without a version the camera frame is assumed.
    """
    frame = "camera"
    try:
        if version is not None:
            spec = VERSIONS.get(version) if isinstance(version, str) else None
            if spec is None:
                return ParseResult("parse_failed", None, f"unknown dataset version {version!r} (allowed: {', '.join(VERSIONS)})")
            frame = spec.frame
        if isinstance(text, (bytes, bytearray, memoryview)):
            text = bytes(text).decode("utf-8", errors="replace")
        if not isinstance(text, str):
            return ParseResult("parse_failed", None, f"expected text, got {type(text).__name__}", frame)
        if len(text) > MAX_TEXT:
            return ParseResult("parse_failed", None, f"text too long ({len(text)} characters; at most {MAX_TEXT})", frame)
        compact = _compact_description(text)
        if compact is not None:
            return _from_object(compact[0], frame, text, compact[1:])
        fast = _fast_object(text)
        if fast is not None:
            return _from_object(fast, frame, text)
        return _from_object(_scan_objects(text), frame, text)
    except _Reject as e:
        return ParseResult("parse_failed", None, str(e), frame)
    except SkeletonError as e:  # a number too large for a float: beyond the bound
        return ParseResult("invalid", None, str(e), frame)
    except Exception as e:  # the parser is total: anything unforeseen is a parse failure too
        return ParseResult("parse_failed", None, f"unexpected {type(e).__name__}: {e}", frame)

