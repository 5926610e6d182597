"""Every subcommand answers hostile input with exit status 2 and one line naming the problem.

The inputs are the ones a probe of the command line found to give tracebacks or unbounded work:
huge finite coordinates, integers beyond float64 and int64, deeply nested JSON, too many nodes
or edges, files of tens of megabytes, unwritable outputs, broken or oversized images and
unreachable MLflow stores (docs/cli.md, "Errors and limits").
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sketch2minsurf.cli import app
from sketch2minsurf.skeleton import MAX_FILE_BYTES, MAX_NODES

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(result) -> str:
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def node(x=0.0, y=0.0, z=0.0, size=0.1):
    return {"x": x, "y": y, "z": z, "size": size}


def two_nodes(**first) -> dict:
    return {"nodes": [node(**first), node(x=0.5)], "edges": [{"source": 0, "target": 1, "type": "solid"}]}


# Skeleton JSON texts that used to raise inside the commands, and what the error must name.
BAD_SKELETONS = {
    "huge_coordinate": (json.dumps(two_nodes(x=1.4e154)), "beyond the bound |x| <= 1e+06"),
    "x_1e300": (json.dumps(two_nodes(x=1e300)), "beyond the bound |x| <= 1e+06"),
    "int_beyond_float64": (json.dumps(two_nodes(x=10**400)), "x = 100000000000...(401 digits) is beyond the bound"),
    "huge_size": (json.dumps(two_nodes(size=1e200)), "beyond the bound |size|"),
    "edge_index_beyond_int64": (
        json.dumps({"nodes": [node(), node(x=0.5)], "edges": [{"source": 0, "target": 10**30, "type": "solid"}]}),
        "edge 0: target 100000000000...(31 digits) is out of range (2 nodes)",
    ),
    "deeply_nested": ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    "too_many_nodes": (
        json.dumps({"nodes": [node(x=i * 0.01) for i in range(MAX_NODES + 1)], "edges": []}),
        f"too many nodes ({MAX_NODES + 1}; at most {MAX_NODES})",
    ),
}


@pytest.fixture
def bad_file(tmp_path):
    def make(name: str) -> Path:
        path = tmp_path / f"{name}.json"
        path.write_text(BAD_SKELETONS[name][0])
        return path

    return make


@pytest.fixture
def big_file(tmp_path) -> Path:
    # a sparse file: the size is what the commands look at, before reading a byte
    path = tmp_path / "big.json"
    with open(path, "wb") as f:
        f.truncate(50 * 1024 * 1024)
    return path


@pytest.mark.parametrize("name", sorted(BAD_SKELETONS))
@pytest.mark.parametrize("command", ["decode", "render", "describe", "score-gt"])
def test_bad_skeleton_files_are_one_line_errors(command, name, bad_file, tmp_path, ring_json):
    path = bad_file(name)
    args = {
        "decode": ("decode", path, "-o", tmp_path / "out"),
        "render": ("render", path, "-o", tmp_path / "out.png"),
        "describe": ("describe", path),
        "score-gt": ("score", ring_json, path),
    }[command]
    msg = one_line_error(run(*args))
    assert BAD_SKELETONS[name][1] in msg
    assert len(msg) < 400


@pytest.mark.parametrize("command", ["decode", "render", "describe", "score-gt", "score-pred"])
def test_a_50_mb_json_is_refused_before_parsing(command, big_file, tmp_path, ring_json):
    args = {
        "decode": ("decode", big_file, "-o", tmp_path / "out"),
        "render": ("render", big_file, "-o", tmp_path / "out.png"),
        "describe": ("describe", big_file),
        "score-gt": ("score", ring_json, big_file),
        "score-pred": ("score", big_file, ring_json),
    }[command]
    t = time.perf_counter()
    msg = one_line_error(run(*args))
    assert time.perf_counter() - t < 5.0
    assert "file too large (52.4 MB; at most" in msg and f"{MAX_FILE_BYTES / 1e6:.1f} MB" in msg


def test_score_records_bad_prediction_lines_and_goes_on(tmp_path, ring_json):
    gt = json.loads(ring_json.read_text())
    n = len(gt["nodes"])
    ok_desc = {"adjacency": [[0] * n for _ in range(n)], "x": [0.1 * i for i in range(n)], "y": [0] * n, "z": [0] * n}
    lines = [
        json.dumps(gt),
        json.dumps({**gt, "nodes": [node(x=1.4e154)] + gt["nodes"][1:]}),  # cdist overflowed here
        json.dumps({**gt, "nodes": [node(x=10**400)] + gt["nodes"][1:]}),  # OverflowError
        json.dumps({**gt, "edges": [{"source": 0, "target": 10**30, "type": "solid"}]}),
        "[" * 100_000 + "]" * 100_000,  # RecursionError in json.loads
        json.dumps({**ok_desc, "x": [1e300] * n}),
        json.dumps({"nodes": [node(x=i) for i in range(10_000)], "edges": []}),  # unbounded work
        json.dumps({**ok_desc, "k" * 1_000_000: 1}),  # a reason that would echo a million characters
        json.dumps({**ok_desc, "size": [0.1, []] + [0.1] * (n - 2)}),  # numpy's own message
        json.dumps(ok_desc),
    ]
    pred = tmp_path / "pred.jsonl"
    pred.write_text("\n".join(lines) + "\n")
    gts = tmp_path / "gt.jsonl"
    gts.write_text("\n".join(json.dumps(gt) for _ in lines) + "\n")
    r = run("score", pred, gts)
    assert r.exit_code == 0, (r.stderr, r.exception)
    out = json.loads(r.stdout)
    status = [s["status"] for s in out["samples"]]
    assert status[0] == "ok" and status[-1] == "ok"
    assert status[1].startswith("invalid: node 0: x = 1.4e+154 is beyond the bound")
    assert status[2].startswith("invalid: node 0: x = 100000000000...(401 digits) is beyond the bound")
    assert status[3].startswith("invalid: edge 0: target")
    assert status[4].startswith("parse_failed")
    assert status[5].startswith("invalid: node 0: x = 1e+300 is beyond the bound")
    assert status[6] == "invalid: too many nodes (10000; at most 256)"
    assert status[7].startswith("parse_failed: unknown key 'kkkk") and len(status[7]) < 250
    assert status[8] == "parse_failed: size[1] must be a number or null (got list)"
    assert out["count"] == len(lines) and out["failures"] == len(lines) - 2
    assert all(0.0 <= s["score"] <= 1.0 for s in out["samples"])


def test_score_ground_truth_with_a_huge_extent_is_named(tmp_path, ring_json):
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({"nodes": [node(x=-1e300), node(x=1e300)], "edges": []}))
    assert "beyond the bound" in one_line_error(run("score", ring_json, gt))


@pytest.mark.parametrize(
    "option, message",
    [
        (("--resolution", "1000"), "resolution 1000 is too fine; use at most 256 cells"),
        (("--resolution", "4"), "use at least 8 cells"),
        (("--thickness", "1e9"), "thickness 1e+09 exceeds the smallest node size 0.08"),
        (("--thickness", "-1"), "thickness must be a number > 0"),
    ],
)
def test_decode_option_ranges(option, message, tmp_path, ring_json):
    assert message in one_line_error(run("decode", ring_json, "-o", tmp_path / "out", *option))
    assert not (tmp_path / "out").exists()


def test_render_resolution_range(tmp_path, ring_json):
    msg = one_line_error(run("render", ring_json, "-o", tmp_path / "out.png", "--resolution", "100000"))
    assert "use at most 256 cells" in msg


def test_decode_edge_limit(tmp_path):
    from sketch2minsurf.decoder.pipes import MAX_DECODE_EDGES

    n = 64
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)][: MAX_DECODE_EDGES + 1]
    sk = {"nodes": [node(x=0.01 * i) for i in range(n)],
          "edges": [{"source": a, "target": b, "type": "solid"} for a, b in pairs]}
    path = tmp_path / "dense.json"
    path.write_text(json.dumps(sk))
    msg = one_line_error(run("decode", path, "-o", tmp_path / "out"))
    assert f"too many edges to decode ({MAX_DECODE_EDGES + 1}; at most {MAX_DECODE_EDGES})" in msg


def test_unwritable_outputs_of_describe_and_parse(tmp_path, ring_json):
    msg = one_line_error(run("describe", ring_json, "-o", tmp_path))
    assert f"{tmp_path}: cannot write the description" in msg
    desc = tmp_path / "d.txt"
    desc.write_text('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0]}')
    msg = one_line_error(run("parse", desc, "-o", tmp_path))
    assert f"{tmp_path}: cannot write the skeleton" in msg


def test_parse_reasons_are_bounded_and_in_our_words(tmp_path):
    text = tmp_path / "t.txt"
    text.write_text(json.dumps({"adjacency": [[0]], "x": [0], "y": [0], "z": [0], "q" * 1_000_000: 1}))
    msg = one_line_error(run("parse", text))
    assert len(msg) < 300 and "unknown key 'qqqq" in msg
    text.write_text('{"adjacency":[[0,1],[1,0]],"x":[0,1],"y":[0,0],"z":[0,0],"size":[0.1,[]]}')
    assert one_line_error(run("parse", text)) == "error: parse_failed: size[1] must be a number or null (got list)"


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


@pytest.fixture
def images(tmp_path):
    from PIL import Image

    ok = tmp_path / "ok.png"
    Image.new("L", (32, 32), 255).save(ok)
    raw = bytearray(ok.read_bytes())
    i = raw.index(b"IDAT")
    raw[i + 4 + struct.unpack(">I", raw[i - 4:i])[0]] ^= 0xFF  # the IDAT chunk's CRC
    bad_crc = tmp_path / "bad_crc.png"
    bad_crc.write_bytes(bytes(raw))
    # 30,000 x 30,000 one-bit pixels in a few hundred bytes: a decompression bomb
    w = 30_000
    rows = zlib.compress(b"".join(b"\x00" + bytes((w + 7) // 8) for _ in range(16)), 9)
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, w, 1, 0, 0, 0, 0))
                     + _png_chunk(b"IDAT", rows) + _png_chunk(b"IEND", b""))
    # 5,000 x 5,000: under Pillow's own limit, over the command's
    big = tmp_path / "big.png"
    big.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", 5000, 5000, 1, 0, 0, 0, 0))
                    + _png_chunk(b"IDAT", rows) + _png_chunk(b"IEND", b""))
    return {"ok": ok, "bad_crc": bad_crc, "bomb": bomb, "big": big}


@pytest.mark.parametrize("image, message", [("bad_crc", "not a readable image"), ("bomb", "image too large"),
                                            ("big", "image too large (5000 x 5000 pixels; at most 16,777,216")])
def test_predict_refuses_broken_and_oversized_images(image, message, images, tmp_path):
    # the model folder does not exist: the image check must come first
    msg = one_line_error(run("predict", images[image], "--model", tmp_path / "no-model"))
    assert f"{images[image]}: {message}" in msg


def test_predict_checks_its_output_before_loading_the_model(images, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    msg = one_line_error(run("predict", images["ok"], "--model", tmp_path / "no-model", "-o", a_file))
    assert "exists and is not a folder" in msg
    msg = one_line_error(run("predict", images["ok"], "--model", tmp_path / "no-model", "-o", a_file / "sub"))
    assert "is not a folder" in msg


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_predict_refuses_a_read_only_output_parent(images, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        msg = one_line_error(run("predict", images["ok"], "--model", tmp_path / "no-model", "-o", ro / "out"))
        assert "is not writable" in msg
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("uri", ["bogus://x", "http://127.0.0.1:9/"])
def test_table_with_a_bad_tracking_uri_is_one_line_within_seconds(uri, tmp_path):
    # a subprocess: the command sets MLflow's HTTP defaults in its own environment
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_HTTP_REQUEST")}
    env["PYTHONPATH"] = str(ROOT)
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "sketch2minsurf.cli", "table", "--params", str(ROOT / "params.yaml"),
                        "--tracking-uri", uri], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert time.perf_counter() - t < 60
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: cannot read the MLflow store {uri}"), p.stderr
    assert "check --tracking-uri" in lines[0]


@pytest.mark.parametrize("size", [0.01, 5e-324])
@pytest.mark.parametrize("command", ["decode", "render"])
def test_a_skeleton_too_long_for_its_sizes_is_named(command, size, tmp_path):
    # once a marching-cubes ValueError, an OverflowError or a ZeroDivisionError
    path = tmp_path / "long.json"
    path.write_text(json.dumps({"nodes": [node(size=size), node(x=1e6 if size == 0.01 else 1.0, size=0.01)],
                                "edges": [{"source": 0, "target": 1, "type": "solid"}]}))
    out = ("-o", tmp_path / "out") if command == "decode" else ("-o", tmp_path / "out.png")
    msg = one_line_error(run(command, path, *out))
    assert "times its smallest size (at most 512)" in msg


def test_render_negative_seed(tmp_path, ring_json):
    assert "the seed must be >= 0" in one_line_error(run("render", ring_json, "-o", tmp_path / "o.png", "--seed", "-1"))
