"""The surface decoder (SPEC section 6): skeleton to relaxed minimal surface and watertight shell.

``build_surface`` gives the multi-tube surface alone (fast, for rendering); ``decode`` adds the
curvature relaxation, the thickened shell and the checks of the report; ``write_outputs`` writes
``surface.ply``, ``solid.ply``, ``report.json`` and the optional formats atomically. Bad input
raises :class:`DecodeError` (a ``ValueError``) with a message naming the nodes or edges.
"""

from .api import DecodeResult, decode, write_outputs
from .build import build_surface
from .config import DEFAULT_CONFIG, DecodeConfig
from .export import FORMATS
from .pipes import DecodeError

__all__ = [
    "build_surface",
    "decode",
    "write_outputs",
    "DecodeResult",
    "DecodeError",
    "DecodeConfig",
    "DEFAULT_CONFIG",
    "FORMATS",
]
