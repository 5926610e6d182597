"""Skeleton repair: each fix on a skeleton the decoder refuses, then a real decode of the result.

Every case starts from a skeleton :func:`check_skeleton` refuses (with the rule the fix is for),
repairs it, and decodes the repaired skeleton with the decoder's own checks: an edge-manifold
surface and a watertight shell. The skeletons are 2 to 5 nodes, so each decode is quick.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sketch2minsurf.decoder import DecodeError, decode
from sketch2minsurf.decoder.pipes import check_skeleton
from sketch2minsurf.decoder.repair import (
    RepairConfig,
    RepairError,
    clean_edges,
    decode_repaired,
    repair,
    repair_topology,
)
from sketch2minsurf.skeleton import Skeleton


def _sk(points, sizes, edges) -> Skeleton:
    sizes = sizes if isinstance(sizes, (list, tuple)) else [sizes] * len(points)
    return Skeleton.from_dict({
        "nodes": [{"x": x, "y": y, "z": z, "size": s} for (x, y, z), s in zip(points, sizes)],
        "edges": [{"source": a, "target": b, "type": "solid"} for a, b in edges],
    })


RING = _sk([(-0.5, 0.5, 0.0), (0.5, 0.5, 0.0), (0.5, -0.5, 0.0), (-0.5, -0.5, 0.0)], 0.12,
           [(0, 1), (1, 2), (2, 3), (3, 0)])
CROSS = _sk([(-0.6, 0.0, 0.0), (0.6, 0.0, 0.0), (0.0, -0.6, 0.0), (0.0, 0.6, 0.0)], 0.1, [(0, 1), (2, 3)])


def _refused(sk: Skeleton, rule: str) -> None:
    with pytest.raises(DecodeError) as e:
        check_skeleton(sk)
    assert e.value.rule == rule, str(e.value)


def _decodes(sk: Skeleton, genus: int | None = None):
    res = decode(sk)  # the decoder's own checks, default settings
    assert res.report["edge_manifold"] and res.report["solid"]["watertight"], res.report
    if genus is not None:
        assert res.report["genus"] == genus
    return res


def _actions(acts) -> list[str]:
    return [a.action for a in acts]


def test_accepted_skeleton_is_left_alone():
    sk, acts = repair(RING)
    assert acts == [] and sk is RING


def test_missing_sizes_are_filled_from_the_edge_length():
    bare = RING.with_sizes(None)
    _refused(bare, "size")
    sk, acts = repair(bare)
    assert _actions(acts) == ["fill_sizes"] and acts[0].nodes == (0, 1, 2, 3)
    assert np.allclose(sk.sizes, 0.15 * 1.0)  # 0.15 x the median edge length 1
    assert np.array_equal(sk.positions, RING.positions)
    _decodes(sk, genus=1)


def test_zero_and_missing_sizes_get_the_median_of_the_given_ones():
    part = RING.with_sizes([0.1, None, 0.0, 0.12])
    _refused(part, "size")
    sk, acts = repair(part)
    assert _actions(acts) == ["fill_sizes"] and acts[0].nodes == (1, 2)
    assert sk.sizes.tolist() == pytest.approx([0.1, 0.11, 0.11, 0.12])
    _decodes(sk, genus=1)


def test_coincident_nodes_joined_by_an_edge_merge():
    chain = _sk([(0, 0, 0), (1, 0, 0), (1, 0, 0), (2, 0.5, 0)], 0.1, [(0, 1), (1, 2), (2, 3)])
    _refused(chain, "coincide")
    sk, acts = repair(chain)
    assert _actions(acts) == ["merge_nodes"] and acts[0].nodes == (1, 2)
    assert (sk.n_nodes, sk.n_edges) == (3, 2)  # the zero-length edge went
    _decodes(sk, genus=0)


def test_coincident_nodes_not_joined_move_apart():
    two = _sk([(0, 0, 0), (1, 0, 0), (1, 0, 0), (2, 0.5, 0)], 0.1, [(0, 1), (2, 3)])
    _refused(two, "coincide")
    sk, acts = repair(two)
    assert _actions(acts)[0] == "spread_nodes" and acts[0].nodes == (1, 2)
    assert (sk.n_nodes, sk.n_edges) == (4, 2)
    assert np.linalg.norm(sk.positions[1] - sk.positions[2]) > 0.2
    _decodes(sk)


def test_all_nodes_at_one_point_without_sizes_are_laid_out_from_the_graph():
    blob = RING.with_positions(np.full((4, 3), 0.3)).with_sizes(None)
    _refused(blob, "size")
    sk, acts = repair(blob)
    assert _actions(acts) == ["fill_sizes", "spread_nodes"]
    assert sk.sizes[0] == pytest.approx(0.15 * 0.6)  # no length in the skeleton: the fallback edge
    assert np.allclose(sk.positions.mean(axis=0), 0.3)  # about the old point
    assert (sk.n_nodes, sk.n_edges) == (4, 4)
    _decodes(sk, genus=1)  # still a ring


def test_sizes_that_do_not_fit_shrink_and_the_shape_stays():
    # coordinates pulled towards their mean: opposite sides 0.5 apart, their pipes need 0.55
    pulled = RING.with_positions(RING.positions * 0.5).with_sizes([0.22] * 4)
    _refused(pulled, "clearance")
    sk, acts = repair(pulled)
    assert set(_actions(acts)) == {"shrink_sizes"}
    assert np.array_equal(sk.positions, pulled.positions) and (sk.sizes < 0.22).all()
    _decodes(sk, genus=1)


def test_crossing_pipes_are_separated():
    _refused(CROSS, "clearance")
    sk, acts = repair(CROSS)
    assert _actions(acts) == ["separate_pipes"] and acts[0].nodes == (0, 1, 2, 3)
    assert sk.sizes.tolist() == CROSS.sizes.tolist()
    # apart along their common normal: out of the plane they were drawn in
    assert abs(sk.positions[0, 2] - sk.positions[2, 2]) > 0.2
    _decodes(sk, genus=0)


def test_open_end_at_a_junction_lengthens_where_shrinking_cannot():
    # node 3 is 0.005 from the junction at node 1: fitting the sizes would take them to 0.003
    tee = _sk([(0, 0, 0), (1, 0, 0), (1, 1, 0), (1.005, 0, 0)], 0.1, [(0, 1), (1, 2), (1, 3)])
    _refused(tee, "junction")
    sk, acts = repair(tee)
    assert _actions(acts)[0] == "lengthen_edge" and acts[0].nodes == (3,)
    assert np.linalg.norm(sk.positions[3] - sk.positions[1]) >= 1.5 * 0.1
    _decodes(sk, genus=0)


def test_open_end_near_a_junction_shrinks_where_it_can():
    tee = _sk([(0, 0, 0), (1, 0, 0), (1, 1, 0), (1.12, 0, 0)], 0.1, [(0, 1), (1, 2), (1, 3)])
    _refused(tee, "junction")
    sk, acts = repair(tee)
    assert _actions(acts)[0] == "shrink_sizes" and np.array_equal(sk.positions, tee.positions)
    _decodes(sk, genus=0)


def test_neighbours_at_a_tiny_angle_open_it():
    vee = _sk([(0, 0, 0), (1, 0, 0), (1, 0.002, 0)], 0.1, [(0, 1), (0, 2)])
    _refused(vee, "overlap")
    sk, acts = repair(vee)
    assert "open_angle" in _actions(acts)
    assert np.linalg.norm(sk.positions[1] - sk.positions[2]) > 0.1
    _decodes(sk, genus=0)


def test_open_end_pointing_at_another_pipe():
    # the pipe 2-3 ends 0.2 below the pipe 0-1, its cut disc inside it
    tee = _sk([(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, -0.2, 0)], 0.05, [(0, 1), (2, 3)])
    _refused(tee, "open_end")
    sk, acts = repair(tee)
    assert _actions(acts) == ["shrink_sizes"]
    _decodes(sk, genus=0)
    # where the sizes may not shrink (a floor above them), the open end moves away instead
    sk, acts = repair(tee, settings=RepairConfig(min_cells=100.0))
    assert _actions(acts) == ["move_open_end"] and acts[0].nodes == (3,)
    assert sk.positions[3, 1] < -0.2 and sk.sizes.tolist() == tee.sizes.tolist()
    _decodes(sk, genus=0)


def test_duplicate_edges_and_self_loops_are_dropped_from_json():
    obj = json.loads(RING.to_json())
    obj["edges"] += [{"source": 1, "target": 0, "type": "solid"}, {"source": 2, "target": 2, "type": "solid"}]
    with pytest.raises(ValueError):
        Skeleton.from_dict(obj)
    clean, acts = clean_edges(obj)
    assert [a.edges for a in acts] == [(5,), (4,)] and Skeleton.from_dict(clean) == RING


def test_wrong_topology_grows_tiny_sizes_or_shrinks_all():
    thin = RING.with_sizes([0.002] * 4)  # under the finest default grid's resolution
    sk, acts = repair_topology(thin)
    assert _actions(acts)[0] == "grow_sizes" and (sk.sizes > 0.002).all()
    sk, acts = repair_topology(RING)
    assert _actions(acts)[0] == "shrink_sizes" and sk.sizes == pytest.approx(RING.sizes * 0.6)


def test_a_loop_too_small_for_its_sizes_is_laid_out_when_the_build_closes_its_hole():
    # the decoder's input rules accept this triangle, but its fat pipes fill the hole
    tri = _sk([(0.0, 0.0, 0.0), (0.02, 0.01, 0.0), (0.01, 0.03, 0.0)], 0.19, [(0, 1), (1, 2), (2, 0)])
    check_skeleton(tri)
    with pytest.raises(DecodeError, match="genus 0 \\(expected 1\\)") as e:
        decode(tri)
    assert e.value.rule == "topology"
    res, acts = decode_repaired(tri)
    assert _actions(acts) == ["spread_nodes"]
    assert res.report["genus"] == 1 and res.report["edge_manifold"] and res.report["solid"]["watertight"]


def test_gives_up_loudly_within_its_round_budget():
    both = CROSS.with_sizes(None)  # needs sizes first, then separated pipes: two rounds
    with pytest.raises(RepairError, match=r"^repair gave up after 1 rounds; the decoder still refuses: pipes") as e:
        repair(both, settings=RepairConfig(max_rounds=1))
    assert "\n" not in str(e.value)
    with pytest.raises(RepairError, match="cannot repair the skeleton: nodes 0, 1, 2, 3 have no size"):
        repair(both, settings=RepairConfig(size_factor=None))
    sk, acts = repair(both)
    assert _actions(acts) == ["fill_sizes", "separate_pipes"]


def test_decode_repaired_records_the_changes_in_the_report():
    res, acts = decode_repaired(CROSS)
    assert res.report["repair"] == [a.to_dict() for a in acts] and res.report["repair"][0]["action"] == "separate_pipes"
    assert set(res.report["repair"][0]) == {"action", "nodes", "detail"}
    assert res.report["edge_manifold"] and res.report["solid"]["watertight"]


# ------------------------------------------------------------------------------------- CLI


def test_cli_refuses_without_repair_and_repairs_with_it(app, tmp_path):
    path = tmp_path / "cross.json"
    obj = json.loads(CROSS.to_json())
    obj["edges"].append({"source": 1, "target": 0, "type": "solid"})  # a duplicate edge too
    path.write_text(json.dumps(obj))
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(tmp_path / "no")])
    err = r.stderr.strip()
    assert r.exit_code == 2 and err.startswith("error: ") and "duplicates edge 0" in err and "\n" not in err
    assert not (tmp_path / "no").exists()
    path.write_text(CROSS.to_json())
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(tmp_path / "no")])
    assert r.exit_code == 2 and "cut through each other" in r.stderr and "\n" not in r.stderr.strip()
    path.write_text(json.dumps(obj))
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(tmp_path / "yes"), "--repair"])
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "yes" / "report.json").read_text())
    assert [a["action"] for a in report["repair"]] == ["drop_edges", "separate_pipes"]
    assert report["repair"][0] == {"action": "drop_edges", "edges": [2], "detail": "second edges between the same two nodes"}
    assert report["edge_manifold"] and report["solid"]["watertight"] and "2 repair(s)" in r.stdout


def test_cli_repair_of_an_accepted_skeleton_lists_nothing(app, tmp_path, ring_json):
    r = CliRunner().invoke(app, ["decode", str(ring_json), "-o", str(tmp_path / "o"), "--repair"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "o" / "report.json").read_text())["repair"] == []
    r = CliRunner().invoke(app, ["decode", str(ring_json), "-o", str(tmp_path / "p")])
    assert "repair" not in json.loads((tmp_path / "p" / "report.json").read_text())


def test_cli_repair_that_gives_up_is_one_line(app, tmp_path):
    path = tmp_path / "bare.json"
    path.write_text(json.dumps({"nodes": [{"x": 0, "y": 0, "z": 0, "size": None}, {"x": 1, "y": 0, "z": 0}],
                                "edges": [{"source": 0, "target": 5, "type": "solid"}]}))
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(tmp_path / "o"), "--repair"])
    assert r.exit_code == 2 and "edge 0: target 5 is out of range" in r.stderr and "\n" not in r.stderr.strip()
