"""Sketch2MinSurf: hand-drawn sketches to editable, manifold minimal surfaces.

The domain package holds the skeleton format (:mod:`sketch2minsurf.skeleton`), frames and
descriptions (:mod:`sketch2minsurf.description`), structural metrics
(:mod:`sketch2minsurf.metrics`) and the command line (:mod:`sketch2minsurf.cli`). It knows
nothing of Prefect, DVC or MLflow, and importing the skeleton or metrics modules never imports
torch.
"""

__version__ = "0.1.0"
