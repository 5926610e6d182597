"""Shared fixtures: a test-sized decoder config and one cached decode per hand-made skeleton.

Decoding is the expensive part of these tests, so each skeleton is decoded once per session and
the tests read the same result. The default config is used as is: its grid (1.8 cells across the
smallest radius, evened out on the exact level set) keeps the whole suite within a couple of
minutes on two cores.
"""

from __future__ import annotations

import pytest

from sketch2minsurf.decoder import DEFAULT_CONFIG, decode

from sketch2minsurf.decoder.examples import SKELETONS

TEST_CONFIG = DEFAULT_CONFIG

_CACHE: dict[str, object] = {}


@pytest.fixture(scope="session")
def decoded():
    """``decoded(name)`` -> DecodeResult for a skeleton of :data:`SKELETONS`, decoded once."""

    def get(name: str):
        if name not in _CACHE:
            _CACHE[name] = decode(SKELETONS[name](), config=TEST_CONFIG)
        return _CACHE[name]

    return get


@pytest.fixture(scope="session")
def app():
    """The decoder's command on a typer app of its own (a second command keeps typer from
    collapsing the group into a single command)."""
    import typer

    from sketch2minsurf.decoder.cli import decode_command

    a = typer.Typer()
    a.command("decode")(decode_command)

    @a.command("other")
    def other() -> None:
        pass

    return a
