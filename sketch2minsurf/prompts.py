"""The three instruction prompts of the datasets (docs/descriptions.md), written out in full.

- ``TextSimple`` (v1): a short request for the skeleton as matrices.
- ``TextExact`` (v2): what the picture is, and the exact output format, coordinates relative to
  the top-left node.
- ``TextDetailed`` (v3, v4): ``TextExact`` plus a step-by-step method, camera-frame coordinates
  and node sizes.

The names are the paper's prompt names on purpose, and each prompt is a plain top-level string
literal: DVC reads this file as a params file, so every dataset stage depends on *its own*
prompt only (``sketch2minsurf/prompts.py: [TextSimple]`` in ``dvc.yaml``) and rewording one
prompt reruns only the versions that use it. Keep them literals (no f-strings, no joins), or
DVC will not see them.
"""

from __future__ import annotations

__all__ = ["TextSimple", "TextExact", "TextDetailed", "PROMPTS", "get_prompt"]

TextSimple = (
    "Look at this picture and work out the topological skeleton of the surface it shows. "
    "Answer with matrices: an adjacency matrix that says which nodes are connected, and the "
    "x, y and z coordinates of the nodes."
)

TextExact = (
    "The picture is a line drawing of a 2D projection of a surface's outline, showing an "
    "approximate 3D minimal surface made of tubes that meet in saddle-shaped junctions.\n"
    "Task: recover the skeleton of that surface.\n"
    "Output one line of JSON with these keys, in this order:\n"
    '- "node_count": the number of nodes N, an integer;\n'
    '- "adjacency": an N x N symmetric matrix whose entry (i, j) is 0 when nodes i and j are '
    "not connected, 1 when a solid edge (the centre line of a tube) joins them, and 2 when a "
    "void edge (a virtual connection between two tube junctions) joins them; the diagonal is 0;\n"
    '- "x", "y", "z": lists of N numbers, the coordinates of the nodes.\n'
    "Coordinates are relative: the origin is the top-left node (the highest node; among nodes "
    "at about the same height, the leftmost), x grows to the right, y grows upwards and z "
    "points out of the picture towards the viewer, in units where the picture is 2 wide. "
    "Round every number to 2 decimals. Output nothing but the JSON."
)

TextDetailed = (
    "The picture shows an approximate 3D minimal surface made of tubes that meet in "
    "saddle-shaped junctions, drawn as lines over grayscale shading (or given as a line "
    "drawing together with a shaded view of the same scene).\n"
    "Task: recover the skeleton of that surface.\n"
    "Work through it step by step:\n"
    "1. Segment the picture into regions: the surface patches, and the voids (holes) that the "
    "surface wraps around.\n"
    "2. Extract the skeleton of each main region. A closed skeleton around a void becomes a loop "
    "of nodes; an open skeleton becomes a chain whose end points and branch points are nodes. "
    "Connect consecutive nodes along the tubes with solid edges.\n"
    "3. Find the internal lines that did not separate regions in step 1 (folds, rims seen "
    "through the surface, tubes passing in front of each other). Each marks further nodes; join "
    "them to the rest with void edges, which run across the tubes rather than along them.\n"
    "4. Make the skeleton one connected whole: where parts lie at different depths, place their "
    "nodes apart along z and connect them, so that every node is reachable from every other.\n"
    "Output one line of JSON with these keys, in this order:\n"
    '- "node_count": the number of nodes N, an integer;\n'
    '- "adjacency": an N x N symmetric matrix whose entry (i, j) is 0 when nodes i and j are '
    "not connected, 1 for a solid edge and 2 for a void edge; the diagonal is 0;\n"
    '- "x", "y", "z": lists of N numbers, the node coordinates in the camera frame: the origin '
    "is the centre of the picture, x runs to the right, y upwards, z out of the picture "
    "towards the viewer, and the picture spans x from -1 at its left edge to 1 at its right "
    "edge;\n"
    '- "size": a list of N numbers, the radius of the tube at each node, in the same units.\n'
    "Round every number to 2 decimals. Output nothing but the JSON."
)

#: Prompts by name, as ``params.yaml`` and :data:`sketch2minsurf.description.VERSIONS` name them.
PROMPTS: dict[str, str] = {"TextSimple": TextSimple, "TextExact": TextExact, "TextDetailed": TextDetailed}


def get_prompt(name: str) -> str:
    """The prompt called ``name``; an unknown name gets an error listing the known ones."""
    try:
        return PROMPTS[name]
    except KeyError:
        raise ValueError(f"unknown prompt {name!r} (allowed: {', '.join(PROMPTS)})") from None
