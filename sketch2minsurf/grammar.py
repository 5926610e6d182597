"""The grammar of a description, as a character automaton and as allowed tokens per step.

Sampling at temperature 1.0 from a small model writes texts that are almost descriptions:
repeated keys, adjacency rows of unequal length, arrays one number short. Generation under the
grammar of the row's description version (docs/descriptions.md) makes every text parse. The
grammar of one version is the compact form :func:`sketch2minsurf.description.describe` writes::

    {"node_count":N,"adjacency":[[0,1,...],...],"x":[...],"y":[...],"z":[...],"size":[...]}

- keys in that order, only those of the version (v1 has no ``node_count``, v1 and v2 no
  ``size``); no spaces;
- ``node_count`` an integer in ``[min_nodes, max_nodes]``; without it (v1) the length of the
  first adjacency row sets N, within the same bounds;
- an N x N adjacency matrix of 0, 1 and 2 with a zero diagonal whose lower triangle mirrors the
  upper one (so every matrix the grammar allows is a valid one);
- arrays of exactly N numbers with one or two decimals (``-0.35``, ``1.0``); coordinates with
  ``|v| < coordinate_limit``, sizes positive (at least 0.01) and below ``size_limit`` (both
  limits are integers that bound the integer part).

JSON Schema cannot tie an array's length to ``node_count``, so the grammar is a small
hand-written state machine rather than a schema: the state after each character is a tuple,
and :meth:`TokenGrammar.allowed` walks a trie of the tokenizer's vocabulary alongside it, so a
token is allowed exactly when every one of its characters is. Tokens that span several
adjacency entries (``0,0,1,``) or a key and a bracket (``],"x":[``) need no special case.
Allowed sets are cached for the states that do not depend on the matrix written so far (the
number arrays, the keys), which is where the walk is longest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from .description import get_version

__all__ = ["GrammarLimits", "DescriptionGrammar", "TokenGrammar"]

# Segment kinds of a description; see DescriptionGrammar.
_LIT, _COUNT, _MATRIX, _ARRAY = range(4)
# Number sub-states: start, after '-', integer digits, after '.', one decimal, two decimals.
_N_START, _N_SIGN, _N_INT, _N_DOT, _N_FRAC1, _N_FRAC2 = range(6)
# Matrix sub-states: expect the outer '[', a row's '[', an entry, ',' or ']' after an entry,
# ',' or the outer ']' after a row.
_M_OPEN, _M_ROW, _M_ENTRY, _M_AFTER_ENTRY, _M_AFTER_ROW = range(5)


@dataclass(frozen=True)
class GrammarLimits:
    """Bounds the grammar puts on what the model may write (``evaluate.grammar`` in params.yaml)."""

    min_nodes: int = 2
    max_nodes: int = 16
    coordinate_limit: int = 10  # |x|, |y|, |z| < this (an integer: it bounds the integer part)
    size_limit: int = 10

    def __post_init__(self) -> None:
        for name in ("min_nodes", "max_nodes", "coordinate_limit", "size_limit"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"evaluate.grammar.{name}: {v!r} must be an integer >= 1")
        if self.min_nodes > self.max_nodes:
            raise ValueError(f"evaluate.grammar needs min_nodes <= max_nodes (got {self.min_nodes}, {self.max_nodes})")


class DescriptionGrammar:
    """The character automaton of one version's descriptions.

    A state is an immutable tuple ``(segment, sub, n, rows)``: the segment being written, its
    sub-state, the node count once known and, inside the adjacency matrix only, the rows written
    so far (strings of digits, needed for the mirrored lower triangle). :meth:`advance` returns
    the next state or ``None`` when the character breaks the grammar; every state that is not
    ``None`` can still be completed, so generation never reaches a dead end.
    """

    def __init__(self, version: str, limits: GrammarLimits | None = None):
        spec = get_version(version)
        self.version = version
        self.limits = limits or GrammarLimits()
        self.min_nodes = int(self.limits.min_nodes)
        self.max_nodes = int(self.limits.max_nodes)
        # Digit strings that begin some allowed node count: a count prefix outside them is a dead end.
        self._count_prefixes = frozenset(str(m)[:k] for m in range(self.min_nodes, self.max_nodes + 1)
                                         for k in range(1, len(str(m)) + 1))
        # Integer parts stay below these bounds: |v| < limit for coordinates.
        self._int_bound = {"coord": self.limits.coordinate_limit, "size": self.limits.size_limit}
        segs: list[tuple] = []
        if spec.node_count:
            segs += [(_LIT, '{"node_count":'), (_COUNT,), (_LIT, ',"adjacency":')]
        else:
            segs += [(_LIT, '{"adjacency":')]
        segs += [(_MATRIX,)]
        for key in ("x", "y", "z"):
            segs += [(_LIT, f',"{key}":['), (_ARRAY, "coord")]
        if spec.sizes:
            segs += [(_LIT, ',"size":['), (_ARRAY, "size")]
        segs += [(_LIT, "}")]
        self._segs = tuple(segs)
        self.initial = self._enter(0, None)

    # ------------------------------------------------------------------ states
    def _enter(self, seg: int, n: int | None) -> tuple:
        if seg >= len(self._segs):
            return (seg, None, n, None)
        kind = self._segs[seg][0]
        if kind == _LIT:
            return (seg, 0, n, None)
        if kind == _COUNT:
            return (seg, 0, None, None)  # sub: the digits' value so far (0: none yet)
        if kind == _MATRIX:
            return (seg, (_M_OPEN, 0, ""), n, ())
        return (seg, (0, _N_START, 0, False), n, None)

    def accepting(self, state: tuple) -> bool:
        """The text so far is a whole description."""
        return state[0] >= len(self._segs)

    def accepts(self, text: str) -> bool:
        """Whether ``text`` is a whole description of this version within the limits."""
        state = self.initial
        for ch in text:
            state = self.advance(state, ch)
            if state is None:
                return False
        return self.accepting(state)

    def cache_key(self, state: tuple, span: int) -> tuple | None:
        """A key shared by the states that allow the same strings of up to ``span`` numbers,
        or None inside the matrix (there the rows written so far matter).

        Past the matrix only the numbers left in the current array and the node count matter,
        and only up to ``span``: a token that cannot reach an array's end cannot tell 5 numbers
        left from 9.
        """
        seg, sub, n, rows = state
        if rows is not None:
            return None
        if n is None:
            return state
        if seg < len(self._segs) and self._segs[seg][0] == _ARRAY:
            k, ns, v, nonzero = sub
            what = self._segs[seg][1]
            # The integer part matters only while digits may still follow it (and then only
            # whether it is zero), a nonzero decimal only for sizes.
            if ns != _N_INT:
                v = 0
            elif v * 10 >= self._int_bound[what]:
                v = -1
            return (seg, min(n - k, span), ns, v, nonzero and what == "size", min(n, span))
        return (seg, sub, min(n, span))

    def advance(self, state: tuple, ch: str) -> tuple | None:
        seg, sub, n, rows = state
        if seg >= len(self._segs):
            return None
        desc = self._segs[seg]
        kind = desc[0]
        if kind == _LIT:
            text = desc[1]
            if ch != text[sub]:
                return None
            if sub + 1 == len(text):
                return self._enter(seg + 1, n)
            return (seg, sub + 1, n, None)
        if kind == _COUNT:
            if "0" <= ch <= "9":  # the prefixes hold no leading zero and nothing above max_nodes
                v = sub * 10 + (ord(ch) - 48)
                return (seg, v, None, None) if str(v) in self._count_prefixes else None
            if sub >= self.min_nodes:
                nxt = self._enter(seg + 1, sub)
                return self.advance(nxt, ch)
            return None
        if kind == _MATRIX:
            return self._advance_matrix(seg, sub, n, rows, ch)
        return self._advance_array(seg, sub, n, desc[1], ch)

    def matrix_window(self, state: tuple, limit: int) -> tuple[list, tuple | None] | None:
        """What the next ``limit`` characters may be, for a state inside a matrix of known size.

        Inside the matrix every character is fixed but the free entries of the upper triangle,
        so the rest of the matrix is a template: ``items[d]`` is a character, ``"F"`` (one of
        0, 1, 2) or an int ``p`` (the same character as the free entry at position ``p``: an
        entry of the lower triangle that mirrors one in the window). ``post`` is the state after
        the matrix's closing bracket when the window reaches it (``len(items)`` characters
        ahead), else None. ``None`` for states outside a matrix or while v1's first row sets N.
        """
        seg, sub, n, rows = state
        if seg >= len(self._segs) or self._segs[seg][0] != _MATRIX or n is None:
            return None
        phase, i, cur = sub
        items: list = []
        free: dict[tuple[int, int], int] = {}  # (row, column) of a free entry -> its position

        def entry(r: int, c: int) -> None:
            if c == r:
                items.append("0")
            elif c > r:
                free[(r, c)] = len(items)
                items.append("F")
            elif c < len(rows):
                items.append(rows[c][r])
            elif c == i and r < len(cur):
                items.append(cur[r])
            else:
                items.append(free[(c, r)])

        # Where the text goes on: row r from column c0, with its '[' first (open_) and a ','
        # before column c0 (comma); body False: row r is closed already.
        if phase == _M_OPEN:
            items.append("[")
            r, c0, open_, comma, body = 0, 0, True, False, True
        elif phase == _M_ROW:
            r, c0, open_, comma, body = i, 0, True, False, True
        elif phase == _M_ENTRY:
            r, c0, open_, comma, body = i, len(cur), False, False, True
        elif phase == _M_AFTER_ENTRY:
            r, c0, open_, comma, body = i, len(cur), False, True, True
        else:
            r, c0, open_, comma, body = i, n, False, False, False
        while True:
            if body:
                if open_:
                    items.append("[")
                for c in range(c0, n):
                    if c > c0 or comma:
                        items.append(",")
                    entry(r, c)
                    if len(items) >= limit:
                        return items[:limit], None
                items.append("]")
            if r + 1 == n:
                items.append("]")
                return (items, self._enter(seg + 1, n)) if len(items) <= limit else (items[:limit], None)
            items.append(",")
            if len(items) >= limit:
                return items[:limit], None
            r, c0, open_, comma, body = r + 1, 0, True, False, True

    def _advance_matrix(self, seg: int, sub: tuple, n: int | None, rows: tuple, ch: str) -> tuple | None:
        phase, i, cur = sub[0], sub[1], sub[2]
        if phase == _M_OPEN:
            return (seg, (_M_ROW, 0, ""), n, rows) if ch == "[" else None
        if phase == _M_ROW:
            return (seg, (_M_ENTRY, i, ""), n, rows) if ch == "[" else None
        if phase == _M_ENTRY:
            j = len(cur)
            if j == i:
                ok = ch == "0"
            elif j < i:
                ok = ch == rows[j][i]  # the lower triangle mirrors the upper one
            else:
                ok = ch in "012"
            return (seg, (_M_AFTER_ENTRY, i, cur + ch), n, rows) if ok else None
        if phase == _M_AFTER_ENTRY:
            width = len(cur)
            if n is None:  # v1: the first row's length is the node count
                if ch == "," and width < self.max_nodes:
                    return (seg, (_M_ENTRY, i, cur), n, rows)
                if ch == "]" and width >= self.min_nodes:
                    return (seg, (_M_AFTER_ROW, i, ""), width, rows + (cur,))
                return None
            if ch == "," and width < n:
                return (seg, (_M_ENTRY, i, cur), n, rows)
            if ch == "]" and width == n:
                return (seg, (_M_AFTER_ROW, i, ""), n, rows + (cur,))
            return None
        # _M_AFTER_ROW
        if ch == "," and i + 1 < n:
            return (seg, (_M_ROW, i + 1, ""), n, rows)
        if ch == "]" and i + 1 == n:
            return self._enter(seg + 1, n)
        return None

    def _advance_array(self, seg: int, sub: tuple, n: int, what: str, ch: str) -> tuple | None:
        """One number of an array after its '[': ``sub`` is (index, number state, integer part,
        whether a decimal so far was nonzero)."""
        k, ns, v, nonzero = sub
        bound = self._int_bound[what]
        digit = "0" <= ch <= "9"
        if ns == _N_START:
            if ch == "-" and what == "coord":
                return (seg, (k, _N_SIGN, 0, False), n, None)
            if digit and ord(ch) - 48 < bound:
                return (seg, (k, _N_INT, ord(ch) - 48, False), n, None)
            return None
        if ns == _N_SIGN:
            if digit and ord(ch) - 48 < bound:
                return (seg, (k, _N_INT, ord(ch) - 48, False), n, None)
            return None
        if ns == _N_INT:
            if digit:
                w = v * 10 + (ord(ch) - 48)
                # no leading zero, and the integer part stays below the bound
                return (seg, (k, _N_INT, w, False), n, None) if v > 0 and w < bound else None
            return (seg, (k, _N_DOT, v, v > 0), n, None) if ch == "." else None
        if ns == _N_DOT:
            return (seg, (k, _N_FRAC1, v, nonzero or ch != "0"), n, None) if digit else None
        if ns == _N_FRAC1 and digit:
            nz = nonzero or ch != "0"
            if what == "size" and not nz:
                return None  # a size of 0.00
            return (seg, (k, _N_FRAC2, v, nz), n, None)
        # a whole number: a separator or the closing bracket; a size of 0.0 must go on
        if what == "size" and not nonzero:
            return None
        if ch == "," and k + 1 < n:
            return (seg, (k + 1, _N_START, 0, False), n, None)
        if ch == "]" and k + 1 == n:
            return self._enter(seg + 1, n)
        return None


class TokenGrammar:
    """A :class:`DescriptionGrammar` over a tokenizer's vocabulary.

    ``vocab`` is the text of every token id (``None`` for special tokens, which the grammar
    never allows); ``eos_ids`` end the text once the description is whole.
    :meth:`allowed` gives the ids allowed after a state and :meth:`feed` the state after a token.
    """

    def __init__(self, grammar: DescriptionGrammar, vocab: Sequence[str | None], eos_ids: Iterable[int]):
        self.grammar = grammar
        self.vocab = list(vocab)
        self.eos_ids = tuple(sorted(set(int(i) for i in eos_ids)))
        if not self.eos_ids:
            raise ValueError("the tokenizer has no end-of-sequence token; constrained decoding needs one to stop")
        # The trie: node = (children by character, ids of the tokens that end here).
        self._root: tuple[dict, list] = ({}, [])
        for tid, text in enumerate(self.vocab):
            if not text:
                continue
            node = self._root
            for ch in text:
                node = node[0].setdefault(ch, ({}, []))
            node[1].append(tid)
        self._longest = max((len(t) for t in self.vocab if t), default=1)
        # How far a matrix template must reach: one past the longest run of matrix characters a
        # token starts with. A token is allowed inside the matrix only if its characters up to
        # the matrix's end are matrix characters, so no token can need a longer window (a
        # vocabulary can hold a whole prompt as one token, and templates that long cost
        # most of a step).
        self._matrix_reach = max((len(t) - len(t.lstrip("012,[]")) for t in self.vocab if t), default=0) + 1
        # Most numbers one token can touch: numbers are separated by ',' or closed by ']', so a
        # token with k of them touches at most k + 1 numbers (one more for the array after).
        # Only tokens made of the characters that can follow the matrix count.
        after = set('0123456789.-,]":[}xyzsie')
        self._span = max((t.count(",") + t.count("]") for t in self.vocab if t and set(t) <= after), default=0) + 2
        self._cache: dict[tuple, tuple[int, ...]] = {}

    @classmethod
    def from_tokenizer(cls, tokenizer, version: str, limits: GrammarLimits | None = None) -> "TokenGrammar":
        """The grammar of ``version`` over a Hugging Face tokenizer's vocabulary.

        Each id is decoded on its own; special tokens are left out, and the end of text is the
        tokenizer's ``eos_token_id`` (one id or several).
        """
        size = len(tokenizer)
        special = set(getattr(tokenizer, "all_special_ids", []) or [])
        vocab: list[str | None] = []
        for tid in range(size):
            if tid in special:
                vocab.append(None)
                continue
            text = tokenizer.decode([tid], skip_special_tokens=False, clean_up_tokenization_spaces=False)
            vocab.append(text if text and "\ufffd" not in text else None)
        eos = tokenizer.eos_token_id
        eos_ids = eos if isinstance(eos, (list, tuple)) else ([] if eos is None else [eos])
        return cls(DescriptionGrammar(version, limits), vocab, eos_ids)

    @property
    def initial(self) -> tuple:
        return self.grammar.initial

    def allowed(self, state: tuple) -> tuple[int, ...]:
        """Ids of the tokens whose every character the grammar allows after ``state`` (the
        end-of-sequence ids once the description is whole)."""
        key = self.grammar.cache_key(state, self._span)
        if key is not None:
            hit = self._cache.get(key)
            if hit is not None:
                return hit
        g = self.grammar
        if g.accepting(state):
            out = self.eos_ids
        else:
            found: list[int] = []
            window = g.matrix_window(state, self._matrix_reach)
            if window is None:
                self._walk(self._root, state, found)
            else:
                self._walk_window(*window, found)
            out = tuple(sorted(found))
        if key is not None:
            self._cache[key] = out
        return out

    def generic_allowed(self, state: tuple) -> tuple[int, ...]:
        """:meth:`allowed` by the character automaton alone, uncached (the reference the matrix
        templates are tested against)."""
        if self.grammar.accepting(state):
            return self.eos_ids
        found: list[int] = []
        self._walk(self._root, state, found)
        return tuple(sorted(found))

    def _walk(self, node: tuple, state: tuple, found: list[int]) -> None:
        """Ids of the tokens below trie ``node`` whose characters the automaton takes from ``state``."""
        advance = self.grammar.advance
        stack = [(node, state)]
        while stack:
            (children, _), s = stack.pop()
            for ch, child in children.items():
                s2 = advance(s, ch)
                if s2 is not None:
                    found.extend(child[1])
                    if child[0]:
                        stack.append((child, s2))

    def _walk_window(self, items: list, post: tuple | None, found: list[int]) -> None:
        """The trie walked along a matrix template (:meth:`DescriptionGrammar.matrix_window`):
        a dictionary look-up per character instead of an automaton step, so the matrix, where
        the allowed set depends on every row written so far and cannot be cached, stays cheap."""
        stack = [(self._root, 0, "")]
        end = len(items)
        while stack:
            node, d, path = stack.pop()
            if d == end:
                if post is not None and node[0]:
                    self._walk(node, post, found)
                continue
            it = items[d]
            chars = "012" if it == "F" else path[it] if type(it) is int else it
            children = node[0]
            for ch in chars:
                child = children.get(ch)
                if child is not None:
                    found.extend(child[1])
                    if child[0]:
                        stack.append((child, d + 1, path + ch))

    def feed(self, state: tuple, token_id: int) -> tuple | None:
        """The state after ``token_id``; ``None`` when the token breaks the grammar."""
        text = self.vocab[token_id] if 0 <= token_id < len(self.vocab) else None
        if not text:
            return None
        for ch in text:
            state = self.grammar.advance(state, ch)
            if state is None:
                return None
        return state

    def accepts(self, text: str) -> bool:
        """Whether ``text`` is a whole description under this grammar (for tests and checks)."""
        return self.grammar.accepts(text)
