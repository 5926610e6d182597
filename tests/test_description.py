"""Descriptions of every version, the round trip, and the total parser."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _strategies import skeletons
from sketch2minsurf.description import VERSIONS, describe, description_dict, parse, reorder_description
from sketch2minsurf.frames import camera_to_pixel, pixel_to_camera, reading_order, relative_anchor, to_frame
from sketch2minsurf.skeleton import Skeleton, SkeletonError


def ring() -> Skeleton:
    return Skeleton(
        [[-0.5, 0.5, 0.0], [0.5, 0.52, 0.0], [0.5, -0.5, 0.2], [-0.5, -0.5, 0.0]],
        [0.1, 0.12, 0.15, 0.15],
        [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)],
        ["solid", "solid", "solid", "solid", "virtual"],
    )


@pytest.mark.parametrize(
    "version, keys",
    [
        ("v1", ["adjacency", "x", "y", "z"]),
        ("v2", ["node_count", "adjacency", "x", "y", "z"]),
        ("v3", ["node_count", "adjacency", "x", "y", "z", "size"]),
        ("v4", ["node_count", "adjacency", "x", "y", "z", "size"]),
    ],
)
def test_keys_and_their_order_per_version(version, keys):
    text = describe(ring(), version)
    assert "\n" not in text
    assert list(json.loads(text)) == keys


def test_relative_frame_puts_the_top_left_node_at_the_origin():
    # Node 1 has the largest y (0.52) but node 0 is within 0.05 of it and further left.
    s = ring()
    assert relative_anchor(s.positions) == 0
    d = description_dict(s, "v1")
    assert (d["x"][0], d["y"][0], d["z"][0]) == (0.0, 0.0, 0.0)
    assert d["x"][1] == 1.0 and d["y"][1] == 0.02
    # The camera frame is kept for v3/v4.
    assert description_dict(s, "v3")["x"] == [-0.5, 0.5, 0.5, -0.5]


def test_rounding_is_two_decimals_without_negative_zero():
    s = Skeleton([[0.123456, -0.001, 0.0], [1.0049, 0.5, -0.004]], [0.1234, 0.2])
    d = description_dict(s, "v4")
    assert d["x"] == [0.12, 1.0] and d["y"] == [0.0, 0.5] and d["z"] == [0.0, 0.0]
    assert d["size"] == [0.12, 0.2]
    assert "-0.0" not in describe(s, "v4")


def test_versions_with_sizes_need_every_size():
    s = Skeleton([[0, 0, 0], [1, 0, 0]], [0.1, None])
    with pytest.raises(SkeletonError, match="node 1 has none"):
        describe(s, "v3")
    assert "size" not in json.loads(describe(s, "v2"))


@pytest.mark.parametrize("version", list(VERSIONS))
@given(s=skeletons(max_nodes=16))
def test_round_trip_keeps_graph_and_coordinates_within_rounding(version, s):
    spec = VERSIONS[version]
    r = parse(describe(s, version), version)
    assert r.ok, r.reason
    assert r.frame == spec.frame
    assert np.array_equal(r.skeleton.adjacency, s.adjacency)
    expected = to_frame(s, spec.frame).positions
    assert np.abs(r.skeleton.positions - expected).max() <= 0.005 + 1e-9
    if spec.sizes:
        assert np.abs(r.skeleton.sizes - s.sizes).max() <= 0.005 + 1e-9
    else:
        assert not r.skeleton.has_any_size


@given(s=skeletons(max_nodes=16), data=st.data())
def test_a_reordered_description_lists_the_same_skeleton_in_the_new_order(s, data):
    order = data.draw(st.permutations(range(s.n_nodes)))
    for version in VERSIONS:
        text = describe(s, version)
        assert reorder_description(text, range(s.n_nodes)) == text
        out = reorder_description(text, order)
        assert list(json.loads(out)) == list(json.loads(text))
        before, after = parse(text, version).skeleton, parse(out, version).skeleton
        assert np.array_equal(after.adjacency, before.permuted(order).adjacency)
        assert np.array_equal(after.positions, before.positions[list(order)])


def test_reordering_needs_a_permutation_of_the_nodes():
    text = describe(ring(), "v4")
    with pytest.raises(ValueError, match="order must be a permutation of 0..3"):
        reorder_description(text, [0, 1, 1, 2])


def test_pixel_mapping_matches_the_render_contract():
    col, row = camera_to_pixel([-1.0, 1.0, 0.0], [1.0, -1.0, 0.0])
    assert col.tolist() == [0.0, 749.0, 374.5] and row.tolist() == [0.0, 749.0, 374.5]
    x, y = pixel_to_camera(col, row)
    assert np.allclose(x, [-1, 1, 0]) and np.allclose(y, [1, -1, 0])


GOOD = '{"node_count":2,"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,0.2]}'


@pytest.mark.parametrize(
    "text, status, reason",
    [
        (GOOD, "ok", None),
        ("Here is the skeleton:\n" + GOOD + "\nHope this helps!", "ok", None),
        (GOOD + GOOD, "ok", None),  # a repeated description: the first one counts
        ('{"adjacency": [[0, 1], [1, 0]], "x": [0, 1', "parse_failed", "truncated JSON"),
        ("no json at all", "parse_failed", "no JSON object in the text"),
        ('{"a": 1}', "parse_failed", "no JSON object with an 'adjacency' key"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "repeated key 'x'"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"x" :[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "repeated key 'x'"),
        ('{"adjacency":[[0,1],[1,0]],"\\u0078":[0,1],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "repeated key 'x'"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,NaN],"y":[0,0],"z":[0,0]}', "parse_failed", "non-finite number NaN"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,Infinity],"y":[0,0],"z":[0,0]}', "parse_failed", "non-finite number Infinity"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1e400],"y":[0,0],"z":[0,0]}', "invalid", "node 1: x is not a finite number"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,' + "9" * 5000 + '],"y":[0,0],"z":[0,0]}', "parse_failed", "malformed JSON"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,-1]}', "invalid", "node 1: size must be >= 0"),
        ('{"adjacency":[[0,1],[0,0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "ok", None),  # asymmetric: upper wins
        ('{"adjacency":[[0,0],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "ok", None),
        ('{"adjacency":[[7,1],[1,5]],"x":[0,1],"y":[0,0],"z":[0,0]}', "ok", None),  # diagonal ignored
        ('{"adjacency":[[0,3],[3,0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "entries must be 0, 1 or 2"),
        ('{"adjacency":[[0,0.5],[0.5,0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "entries must be 0, 1 or 2"),
        ('{"adjacency":[[0,"1"],["1",0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "entries must be 0, 1 or 2"),
        ('{"adjacency":[[0,1],[1]],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "unequal lengths"),
        ('{"adjacency":[[0,1,0],[1,0,0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "must be 2 x 2"),
        ('{"adjacency":[[[0]]],"x":[0],"y":[0],"z":[0]}', "parse_failed", "must be 1 x 1"),
        ('{"adjacency":[],"x":[],"y":[],"z":[]}', "parse_failed", "non-empty"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1,2],"y":[0,0],"z":[0,0]}', "parse_failed", "x has 3 entries for 2 nodes"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,"a"],"y":[0,0],"z":[0,0]}', "parse_failed", "x[1] must be a number (got str)"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0]}', "parse_failed", "missing key 'z'"),
        ('{"node_count":3,"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0]}', "parse_failed", "node_count 3 disagrees"),
        ('{"node_count":true,"adjacency":[[0]],"x":[0],"y":[0],"z":[0]}', "parse_failed", "node_count must be an integer"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"colour":1}', "parse_failed", "unknown key 'colour'"),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,null]}', "ok", None),
        ('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,"big"]}', "parse_failed", "size[1] must be a number"),
        ('{"adjacency": ' + "[" * 100000 + "]" * 100000 + "}", "parse_failed", "malformed JSON"),
        ('{"adjacency": {"a": {"b": [1, {"c": null}]}}, "x": 1, "y": 2, "z": 3}', "parse_failed", "adjacency must be"),
        ("{" * 5000, "parse_failed", "JSON"),
    ],
)
def test_parser_cases(text, status, reason):
    r = parse(text)
    assert r.status == status, r.reason
    if reason is not None:
        assert reason in r.reason and "\n" not in r.reason
    assert (r.skeleton is not None) == (status == "ok")


def test_parser_partial_sizes_and_unknown_version():
    r = parse('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,null]}')
    assert r.skeleton.sizes[0] == 0.1 and np.isnan(r.skeleton.sizes[1])
    assert parse(GOOD, "v9").status == "parse_failed"
    assert parse(GOOD.encode(), "v1").ok  # bytes are decoded as UTF-8
    assert parse(None).status == "parse_failed"


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(
        st.sampled_from(["adjacency", "x", "y", "z", "size", "node_count", "q"]), children, max_size=6),
    max_leaves=30,
)


@settings(max_examples=300)
@given(st.one_of(st.text(), st.binary()))
def test_parser_never_raises_on_arbitrary_text_or_bytes(text):
    r = parse(text)
    assert r.status in {"ok", "parse_failed", "invalid"}
    assert r.ok == (r.skeleton is not None)


@settings(max_examples=300)
@given(json_values, st.text(max_size=10), st.integers(0, 200))
def test_parser_never_raises_on_json_shaped_junk(value, noise, cut):
    text = noise + json.dumps({"adjacency": value, "x": value, "y": [0], "z": [0]}) if isinstance(value, list) else json.dumps(value)
    for t in (text, text[:cut], text + text):
        r = parse(t)
        assert r.status in {"ok", "parse_failed", "invalid"}
        if r.ok:
            assert r.skeleton.n_nodes >= 1


def _same_parse(a, b) -> bool:
    if (a.status, a.reason) != (b.status, b.reason):
        return False
    if a.skeleton is None or b.skeleton is None:
        return a.skeleton is b.skeleton
    x, y = a.skeleton, b.skeleton
    return (np.array_equal(x.positions, y.positions) and np.array_equal(x.sizes, y.sizes, equal_nan=True)
            and np.array_equal(x.edges, y.edges) and np.array_equal(x.edge_types, y.edge_types)
            and x.operators == y.operators)


@settings(max_examples=60)
@pytest.mark.parametrize("version", sorted(VERSIONS))
@given(s=skeletons(max_nodes=16))
def test_fast_paths_agree_with_the_general_parser(version, s):
    # The compact text is read by orjson and the adjacency straight from the text; the
    # indented one by orjson and bytes(); with text in front, by the exact stdlib decoder.
    d = description_dict(s, version)
    compact = describe(s, version)
    r = parse(compact, version)
    assert r.ok
    assert _same_parse(r, parse(json.dumps(d, indent=1), version))
    assert _same_parse(r, parse("Answer: " + compact, version))


@pytest.mark.parametrize(
    "adjacency",
    [
        "[[0,10],[10,0]]",  # two digits per entry
        "[[12,[11]],[0,0]]",  # as many digits as a 2 x 2 matrix, but a nested row
        "[[0,[1]],[1,0]]",
        "[[0,1],[1,0],[1,1]]",
        "[[0,1,0],[1,0,0]]",
        "[[0,true],[true,0]]",
        "[[0,1.0],[1,0]]",
        "[[0,-1],[1,0]]",
        "[[0,2],[2,0]]",
    ],
)
def test_the_compact_matrix_reader_steps_aside_for_anything_unusual(adjacency):
    body = '"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]'
    compact = '{"adjacency":' + adjacency + "," + body + "}"
    spaced = '{"adjacency": ' + adjacency.replace(",", ", ") + ", " + body + "}"
    assert _same_parse(parse(compact), parse(spaced)), (parse(compact), parse(spaced))


@pytest.mark.parametrize(
    "text",
    [
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}',
        '{"q":{"adjacency":[[0]]},"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]} and more',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}{"adjacency":[[0]]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1e400],"y":[0.0,0.0],"z":[0.0,0.0]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,NaN],"y":[0.0,0.0],"z":[0.0,0.0]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0],"size":[0.1,-1]}',
        '{"node_count":3,"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0],"size":[0.1,null]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,true],"y":[0.0,0.0],"z":[0.0,0.0],"size":[true,false]}',
        '{"adjacency":[[0,1],[1,0]],"\\u0078":[0.0,1.0],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0]}',
        '{"adjacency":[[0]],"x":[0.5],"y":[0.5],"z":[0.5]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0]}',
        '{"adjacency":[[0,1],[1,0]],"x":[0.0,1.0],"y":[0.0,0.0],"z":[0.0,0.0],"colour":1}',
    ],
)
def test_the_compact_matrix_reader_agrees_on_whole_texts(text):
    # One space after the key sends the same text past the compact reader.
    spaced = text.replace('"adjacency":[[', '"adjacency": [[')
    assert spaced != text
    assert _same_parse(parse(text), parse(spaced)), (parse(text), parse(spaced))


# Values a model (or a fuzzer) may put where a number belongs; each path of the parser (the
# compact reader, orjson, the exact stdlib decoder behind prose) must give them the same status.
HOSTILE_VALUES = [True, False, None, 2.0, 1.0, 0.5, 3, -1, 2**63 + 1, 2**64 + 1, 10**30, -(10**30),
                  10**400, 1e300, -1e7, 1e6, "a", [], [1], {}]


@settings(max_examples=200)
@given(s=skeletons(max_nodes=8), version=st.sampled_from(sorted(VERSIONS)), data=st.data())
def test_every_parse_path_gives_a_hostile_value_the_same_status(s, version, data):
    d = description_dict(s, version)
    key = data.draw(st.sampled_from(list(d)))
    value = data.draw(st.sampled_from(HOSTILE_VALUES))
    if key == "node_count":
        d[key] = value
    elif key == "adjacency":
        n = len(d[key])
        i, j = data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, n - 1))
        d[key][i][j] = value
    else:
        d[key][data.draw(st.integers(0, len(d[key]) - 1))] = value
    compact = json.dumps(d, separators=(",", ":"))
    texts = [compact, json.dumps(d), json.dumps(d, indent=1), "Answer: " + compact + " (end)",
             "true story: " + json.dumps(d) + "\nfalse alarm"]
    results = [parse(t, version) for t in texts]
    # The status agrees; a reason may quote the number as the path read it (orjson reads an
    # integer beyond 64 bits as a float).
    assert len({r.status for r in results}) == 1, [(t[:80], r.label) for t, r in zip(texts, results)]
    for r in results:
        assert r.reason is None or (len(r.reason) <= 200 and "\n" not in r.reason)


@pytest.mark.parametrize(
    "value, status, reason",
    [
        ("true", "parse_failed", "adjacency entries must be 0, 1 or 2, not true/false"),
        (str(10**30), "parse_failed", "adjacency entries must be 0, 1 or 2"),
        (str(2**63 + 1), "parse_failed", "adjacency entries must be 0, 1 or 2"),
    ],
)
def test_adjacency_entry_rules_on_every_path(value, status, reason):
    d = '{"node_count":2,"adjacency":[[0,%s],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0]}' % value
    for t in (d, d.replace(",", ", "), "Here: " + d + " done"):
        r = parse(t)
        assert (r.status, reason in r.reason) == (status, True), (t, r.label)


@pytest.mark.parametrize("value", ["2.0", "2e0", "true", str(2**64 + 2), str(10**400)])
def test_node_count_must_be_an_integer_on_every_path(value):
    d = '{"node_count":%s,"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0]}' % value
    results = [parse(t) for t in (d, d.replace(",", ", "), "Here: " + d + " done")]
    assert {r.status for r in results} == {"parse_failed"}
    assert all(r.reason.startswith("node_count") for r in results), [r.reason for r in results]


@pytest.mark.parametrize("value", [str(2**63 + 5), str(2**64 + 5), str(10**30), "1" + "0" * 400, "1e300", "-2e6"])
def test_numbers_beyond_the_bound_are_invalid_on_every_path(value):
    d = '{"node_count":2,"adjacency":[[0,1],[1,0]],"x":[%s,0.5],"y":[0,0],"z":[0,0],"size":[0.1,0.1]}' % value
    results = [parse(t) for t in (d, d.replace(",", ", "), "Here: " + d + " done")]
    assert {r.status for r in results} == {"invalid"}
    assert all("is beyond the bound |x| <= 1e+06" in r.reason for r in results)
    assert parse(d.replace(value, "1e6", 1)).ok  # the bound itself is allowed


def test_reasons_are_cut_to_one_bounded_line():
    r = parse('{"adjacency":[[0]],"x":[0],"y":[0],"z":[0],"' + "k" * 1_000_000 + '":1}')
    assert r.status == "parse_failed" and len(r.reason) <= 200
    from sketch2minsurf.description import ParseResult

    long = ParseResult("invalid", None, "a " * 500 + "\nb")
    assert len(long.reason) == 200 and long.reason.endswith("\u2026") and "\n" not in long.reason


def test_reading_order_goes_top_to_bottom_and_left_to_right_within_the_tolerance():
    # y 0.50 and 0.47 are one "row" (within 0.05): the left one first; then 0.1, then -0.4.
    pos = np.array([[0.0, -0.4, 0], [0.6, 0.50, 0], [-0.3, 0.1, 0], [0.2, 0.47, 0], [0.9, 0.1, 0]])
    assert reading_order(pos) == [3, 1, 2, 4, 0]
    assert reading_order(pos[:0]) == []


@given(s=skeletons(max_nodes=16))
def test_reading_order_is_a_permutation_led_by_the_relative_anchor(s):
    order = reading_order(s.positions)
    assert sorted(order) == list(range(s.n_nodes))
    if s.n_nodes:
        assert order[0] == relative_anchor(s.positions)
