"""The canonical skeleton format: validation messages, round trips, atomic saves."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given

from _strategies import skeletons
from sketch2minsurf.skeleton import SOLID, VIRTUAL, Skeleton, SkeletonError


def node(x=0.0, y=0.0, z=0.0, size=0.1):
    return {"x": x, "y": y, "z": z, "size": size}


def sk(nodes, edges=()):
    return Skeleton.from_dict({"nodes": list(nodes), "edges": list(edges)})


@pytest.mark.parametrize(
    "obj, message",
    [
        ({"nodes": [node(), node(1)], "edges": [{"source": 0, "target": 9, "type": "solid"}]},
         "edge 0: target 9 is out of range (2 nodes)"),
        ({"nodes": [node(), node(1)], "edges": [{"source": 1, "target": 1, "type": "solid"}]},
         "edge 0: self-loop on node 1"),
        ({"nodes": [node(), node(1)], "edges": [{"source": 0, "target": 1, "type": "solid"},
                                                 {"source": 1, "target": 0, "type": "virtual"}]},
         "edge 1: duplicates edge 0 (nodes 0-1)"),
        ({"nodes": [node(), node(1)], "edges": [{"source": 0, "target": 1, "type": "dashed"}]},
         "edge 0: unknown type 'dashed' (allowed: solid, virtual)"),
        ({"nodes": [node(), node(1)], "edges": [{"source": 0, "target": 1, "type": "virtual", "operator": "glue"}]},
         "edge 0: unknown operator 'glue' (allowed: link, merge, offlink)"),
        ({"nodes": [node(), node(1)], "edges": [{"source": 0, "target": 1, "type": "solid", "operator": "merge"}]},
         "edge 0: operator 'merge' applies to virtual edges only"),
        ({"nodes": [node(), node(size=-0.1)], "edges": []}, "node 1: size must be >= 0"),
        ({"nodes": [node(), node(y=float("nan"))], "edges": []}, "node 1: y is not a finite number"),
        ({"nodes": [node(), {"x": 0, "y": 0}], "edges": []}, "node 1: missing z"),
        ({"nodes": [node(), node(x="1")], "edges": []}, "node 1: x must be a number"),
        ({"nodes": [node(x=True)], "edges": []}, "node 0: x must be a number"),
        ({"nodes": [], "edges": []}, "skeleton has no nodes"),
        ({"nodes": [node()], "edges": [], "extra": 1}, "unknown skeleton key(s) ['extra']"),
        ({"nodes": [node(), node(1)], "edges": [{"source": 0.0, "target": 1, "type": "solid"}]},
         "edge 0: source must be a node index"),
        ([1, 2], "a skeleton is a JSON object"),
    ],
)
def test_validation_names_the_node_or_edge_and_rule(obj, message):
    with pytest.raises(SkeletonError) as info:
        Skeleton.from_dict(obj)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_sizes_may_be_missing_in_a_prediction():
    s = sk([node(size=None), {"x": 1, "y": 0, "z": 0}])
    assert not s.has_sizes and not s.has_any_size
    assert s.to_dict()["nodes"][1]["size"] is None


def test_virtual_operator_defaults_to_link_and_adjacency_codes():
    s = sk([node(), node(1), node(2)], [{"source": 0, "target": 1, "type": "solid"},
                                        {"source": 2, "target": 1, "type": "virtual"}])
    assert s.operators == (None, "link")
    assert s.adjacency.tolist() == [[0, SOLID, 0], [SOLID, 0, VIRTUAL], [0, VIRTUAL, 0]]
    assert s.cycle_rank() == 0 and s.components() == 1


def test_cycle_rank_of_a_square_ring_is_one():
    s = sk([node(0, 0), node(1, 0), node(1, 1), node(0, 1)],
           [{"source": i, "target": (i + 1) % 4, "type": "solid"} for i in range(4)])
    assert s.cycle_rank() == 1


def test_arrays_are_read_only():
    s = sk([node(), node(1)])
    with pytest.raises(ValueError):
        s.positions[0, 0] = 5.0


@given(skeletons())
def test_dict_round_trip(s):
    assert Skeleton.from_dict(json.loads(s.to_json())) == s


@given(skeletons(min_nodes=2))
def test_permuted_keeps_the_graph(s):
    order = np.random.default_rng(0).permutation(s.n_nodes)
    p = s.permuted(order)
    assert np.array_equal(p.positions, s.positions[order])
    assert sorted(np.sort(order[p.edges], axis=1).tolist()) == sorted(np.sort(s.edges, axis=1).tolist())


def test_save_is_atomic_and_load_names_the_file(tmp_path):
    s = sk([node(), node(1)], [{"source": 0, "target": 1, "type": "solid"}])
    path = tmp_path / "sub" / "s.json"
    s.save(path)
    assert Skeleton.load(path) == s
    assert [p.name for p in path.parent.iterdir()] == ["s.json"]  # no temporary file left behind
    bad = tmp_path / "bad.json"
    bad.write_text('{"nodes": [')
    with pytest.raises(SkeletonError, match="bad.json: not valid JSON"):
        Skeleton.load(bad)
    with pytest.raises(SkeletonError, match="no such file"):
        Skeleton.load(tmp_path / "missing.json")


def test_importing_the_domain_modules_does_not_import_torch():
    code = (
        "import sys, sketch2minsurf.skeleton, sketch2minsurf.metrics, sketch2minsurf.description, "
        "sketch2minsurf.scoring, sketch2minsurf.frames, sketch2minsurf.cli; "
        "assert 'torch' not in sys.modules, 'torch was imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_atomic_writes_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from sketch2minsurf.io import atomic_write_bytes

    umask = os.umask(0o022)
    try:
        out = atomic_write_bytes(tmp_path / "a.bin", b"x")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o644
    assert out.read_bytes() == b"x"


@given(skeletons(min_nodes=2, max_nodes=12), skeletons(min_nodes=2, max_nodes=12))
def test_batched_spectra_are_the_ones_computed_alone(a, b):
    from sketch2minsurf.skeleton import laplacian_spectra

    fresh = [Skeleton(s.positions, s.sizes, s.edges, s.edge_types, s.operators) for s in (a, b, b)]
    alone = [Skeleton(s.positions, s.sizes, s.edges, s.edge_types, s.operators).laplacian_spectrum for s in (a, b, b)]
    got = laplacian_spectra(*fresh)
    for g, want, s in zip(got, alone, fresh):
        assert np.array_equal(g, want)  # bit for bit, batched or not
        assert s.laplacian_spectrum is g and not g.flags.writeable
    assert a._extent == a.bbox[1] and b._extent == b.bbox[1]
    # the pair path of the metrics: two skeletons with the same node count
    other = b if b.n_nodes == a.n_nodes else a.permuted(list(range(a.n_nodes))[::-1])
    pair = [Skeleton(s.positions, s.sizes, s.edges, s.edge_types, s.operators) for s in (a, other)]
    got = laplacian_spectra(*pair)
    for g, s in zip(got, pair):
        want = Skeleton(s.positions, s.sizes, s.edges, s.edge_types, s.operators).laplacian_spectrum
        assert np.array_equal(g, want) and s.laplacian_spectrum is g and not g.flags.writeable
