"""The surface decoder (docs/decoder.md): skeleton to relaxed minimal surface and watertight shell.

``build_surface`` gives the multi-tube surface alone (fast, for rendering); ``decode`` adds the
curvature relaxation, the thickened shell and the checks of the report; ``write_outputs`` writes
``surface.ply``, ``solid.ply``, ``report.json`` and the optional formats atomically. Bad input
raises :class:`DecodeError` (a ``ValueError``) with a message naming the nodes or edges.
"""

from sketch2minsurf._lazy import lazy_getattr

# Names load on first use (PEP 562): `s2ms score` registers the decode command without paying
# for trimesh, pymeshlab and scikit-image until a decode really runs.
_LAZY = {
    "decode": "api", "write_outputs": "api", "DecodeResult": "api",
    "build_surface": "build",
    "DEFAULT_CONFIG": "config", "DecodeConfig": "config",
    "FORMATS": "export",
    "DecodeError": "pipes",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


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
