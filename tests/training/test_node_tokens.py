"""Node tokens: fast_vlm's tower emits one image token per detected node, in reading order."""

from __future__ import annotations

import json

import pytest
import torch

from sketch2minsurf.training.data import load_ground_truth, load_records
from sketch2minsurf.training.pretrain import BaseModelParams

from tiny_fixtures import tiny_model


def _tower(tokens: int = 4, threshold: float = 0.4):
    from transformers import ResNetConfig

    from sketch2minsurf.models.node_tokens import _classes

    cfg = ResNetConfig(num_channels=3, embedding_size=4, hidden_sizes=[8, 16, 16], depths=[1, 1, 1], layer_type="basic",
                       downsample_in_first_stage=False, hidden_size=16, s2ms_node_tokens=tokens, s2ms_node_threshold=threshold)
    return _classes()[0](cfg)


def test_detect_finds_the_peaks_above_the_threshold_in_reading_order():
    tower = _tower(tokens=4)
    logits = torch.full((1, 1, 8, 8), -6.0)
    # Three nodes (heat 0.9) and a weak peak (0.2); the bottom one is the strongest.
    for (r, c), heat in {(6, 1): 0.95, (1, 5): 0.9, (1, 2): 0.9, (4, 6): 0.2}.items():
        logits[0, 0, r, c] = torch.logit(torch.tensor(heat))
    x, y, score, present, cell = tower.detect(logits)
    assert present.tolist() == [[True, True, True, False]]
    # Reading order: the top row first (largest y), left to right, then downwards; the absent peak last.
    assert cell.tolist() == [[1 * 8 + 2, 1 * 8 + 5, 6 * 8 + 1, 4 * 8 + 6]]
    # A lone peak sits at its cell's centre: column 2 of 8 is x = (2.5 / 8) * 2 - 1.
    assert x[0, 0].item() == pytest.approx(2.5 / 8 * 2 - 1, abs=1e-3)
    assert y[0, 0].item() == pytest.approx(1 - 1.5 / 8 * 2, abs=1e-3)
    # The heat's centroid moves a peak towards its brighter neighbour.
    logits[0, 0, 1, 3] = torch.logit(torch.tensor(0.5))
    x2, *_ = tower.detect(logits)
    assert x2[0, 0] > x[0, 0]


def test_the_tower_emits_grid_tokens_then_node_tokens_that_carry_the_count():
    tower = _tower(tokens=4).eval()
    out = tower(torch.rand(2, 3, 64, 64))
    assert out.last_hidden_state.shape == (2, 16, 1, 16 + 4)  # a 4 x 4 grid at stride 16, then 4 node tokens
    nodes = tower.node_features(torch.full((1, 1, 8, 8), -6.0), torch.zeros(1, 16, 8, 8), torch.zeros(1, 16, 2, 2))
    # No peak above the threshold: the count one-hot says 0 in every node token, and every token knows its place.
    count = nodes[0, :, -(17 + 4):-4]
    assert count[:, 0].tolist() == [1.0] * 4 and count[:, 1:].sum() == 0
    assert torch.equal(nodes[0, :, -4:], torch.eye(4))


def test_bad_node_token_settings_name_the_fix():
    from sketch2minsurf.models.tiny import TinyModelConfig

    from sketch2minsurf.models.tiny import node_token_count

    with pytest.raises(ValueError, match="node_tokens: 20 must be 0 to 16"):
        TinyModelConfig(node_tokens=20)
    with pytest.raises(ValueError, match="needs two or more conv_widths"):
        TinyModelConfig(conv_widths=(32,), image_size=224, node_tokens=4)
    # Like the conv_* settings, the node tokens are fast_vlm's: the other towers have none.
    assert node_token_count(TinyModelConfig(arch="llava")) == 0 and node_token_count(TinyModelConfig()) == 16
    with pytest.raises(ValueError, match="node_threshold"):
        TinyModelConfig(node_tokens=4, node_threshold=1.5)
    for name in ("node_copy", "heat_context"):
        with pytest.raises(ValueError, match=f"base_model.model.{name}: 'yes' must be true or false"):
            TinyModelConfig.from_dict({name: "yes"})
    with pytest.raises(ValueError, match="heat_stride: 16 must be 8 or 4"):
        TinyModelConfig(heat_stride=16)


@pytest.mark.parametrize("stride", [8, 4])
def test_the_heatmap_reads_the_stage_of_its_stride(stride):
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny
    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.training.heatmap import heat_stage

    cfg = TinyModelConfig(arch="fast_vlm", image_size=224, heat_stride=stride)
    model = build_tiny(cfg, train_tokenizer(['{"x":[0.1]}'] * 3, 300), seed=0)
    tower = model.model.vision_tower
    _, channels, grid = heat_stage(model, cfg)
    assert tower.heat_head[0].in_channels == channels == cfg.conv_widths[0 if stride == 4 else 1] and grid == 224 // stride
    with torch.no_grad():
        tower(pixel_values=torch.rand(1, 3, 224, 224))
    assert tower.heat_logits.shape == (1, 1, grid, grid)


def test_the_copy_head_makes_the_attended_node_coordinate_the_likeliest_number():
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny
    from sketch2minsurf.models.tokenizer import number_values, train_tokenizer

    texts = ['{"x":[%s]}' % ",".join(f"{v / 100:.2f}" for v in range(-100, 101, 3))] * 5
    tok = train_tokenizer(texts, 400)
    cfg = TinyModelConfig.from_dict({**tiny_model("fast_vlm"), "node_tokens": 4, "vocab_size": 400})
    model = build_tiny(cfg, tok).eval()
    values = number_values(tok)
    assert torch.equal(model.copy_is_number.bool(), ~torch.isnan(values))
    hidden = torch.zeros(1, 3, cfg.hidden_size)
    assert model.copy_bias(hidden) is None  # no picture seen yet: nothing to copy
    feats = torch.zeros(1, 4, model.copy_key.in_features)
    x, y = torch.tensor([[0.5, -0.35, 0.0, 0.0]]), torch.tensor([[0.2, 0.7, 0.0, 0.0]])
    present = torch.tensor([[False, True, False, False]])  # one node found: every query attends to it
    model.model.vision_tower.copy_nodes = (feats, x, y, present)
    model.copy_first_image = (torch.tensor([0]), torch.tensor([True]))
    with torch.no_grad():
        model.copy_select.weight.zero_()
        model.copy_select.bias.copy_(torch.tensor([20.0, -20.0, -20.0]))  # "the next token is an x"
        bias = model.copy_bias(hidden)
    number = ~torch.isnan(values)
    best = values[number][bias[0, 0][number].argmax()]
    assert best.item() == pytest.approx(-0.35, abs=0.015)  # the value nearest the node's x
    assert bias[0, 0][~number].abs().max() == 0  # the other tokens are left to the language model
    with torch.no_grad():
        model.copy_select.bias.copy_(torch.tensor([-20.0, -20.0, 20.0]))  # "neither"
        assert model.copy_bias(hidden).abs().max() < 1e-3
    # A record with two pictures (a line drawing and its shaded view) copies from its first: the
    # second record's nodes are those of the third picture.
    per_image = model.config.image_seq_length
    image, text = model.config.image_token_id, int(tok.convert_tokens_to_ids("<|im_end|>"))
    ids = torch.tensor([[image] * (2 * per_image) + [text] * 3, [text] * per_image + [image] * per_image + [text] * 3])
    with torch.no_grad():
        out = model(input_ids=ids, pixel_values=torch.rand(3, 3, cfg.image_size, cfg.image_size))
    assert model.copy_first_image[0].tolist() == [0, 2] and torch.isfinite(out.logits).all()


def _copy_model(texts, vocab: int = 400, tokens: int = 4):
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny
    from sketch2minsurf.models.tokenizer import train_tokenizer

    tok = train_tokenizer(texts, vocab)
    cfg = TinyModelConfig.from_dict({**tiny_model("fast_vlm"), "node_tokens": tokens, "vocab_size": vocab})
    return build_tiny(cfg, tok).eval(), tok, cfg


_DESCRIPTION = '{"node_count":3,"adjacency":[[0,1,0],[1,0,1],[0,1,0]],"x":[-0.5,0.3,0.9],"y":[0.2,-0.4,0.9],"z":[0.0,0.1,0.2],"size":[0.1,0.1,0.1]}'


def test_the_list_context_gives_every_position_its_list_and_the_index_of_the_next_entry():
    from sketch2minsurf.models.tokenizer import list_key_codes

    # Numbers in the texts' own ranges, so that the tokenizer isolates them as it does the datasets'.
    model, tok, _ = _copy_model([_DESCRIPTION] * 3 + ["-0.5 0.3 0.9 0.2 -0.4 0.0 0.1"] * 20, vocab=500)
    codes = list_key_codes(tok)
    assert {int(codes[tok.convert_tokens_to_ids(t)]) for t in tok.get_vocab() if 'x":' in tok.convert_tokens_to_string([t])} == {1}
    ids = torch.tensor([tok(_DESCRIPTION)["input_ids"]])
    key, number, index = model.list_context(ids, fresh=True)
    text = [tok.decode([i]) for i in ids[0].tolist()]
    numbers = [(text[j], int(key[0, j]), int(index[0, j - 1])) for j in range(1, len(text)) if number[0, j]]
    # Each number sees, at the position before it, its own list and how many entries came first.
    assert [(k, i) for _, k, i in numbers[:6]] == [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)]
    assert {k for _, k, _ in numbers[6:]} == {3}  # z and size: neither x nor y
    # Generation feeds the tokens in pieces: carried over, the context is the same.
    head = model.list_context(ids[:, :17], fresh=True)
    tail = model.list_context(ids[:, 17:], fresh=False)
    for whole, a, b in zip((key, number, index), head, tail):
        assert torch.equal(whole, torch.cat([a, b], 1))
    assert not torch.equal(model.list_context(ids[:, 17:], fresh=True)[0], key[:, 17:])


def test_the_copy_head_copies_the_kth_node_of_the_list_by_its_index():
    from sketch2minsurf.models.node_tokens import COPY_DIM
    from sketch2minsurf.models.tokenizer import number_values

    model, tok, cfg = _copy_model(['{"x":[%s]}' % ",".join(f"{v / 100:.2f}" for v in range(-100, 101, 3))] * 5)
    k = model.copy_index.num_embeddings - 1
    feats = torch.zeros(1, k, model.copy_key.in_features)
    feats[0, :, -k:] = torch.eye(k)  # the place one-hots, the node features' last columns
    x = torch.tensor([[0.5, -0.35, 0.8, 0.1]])
    model.model.vision_tower.copy_nodes = (feats, x, torch.zeros_like(x), torch.ones_like(x, dtype=torch.bool))
    model.copy_first_image = (torch.tensor([0]), torch.tensor([True]))
    with torch.no_grad():
        for m in (model.copy_query, model.copy_key, model.copy_select):
            m.weight.zero_()
            m.bias.zero_()
        model.copy_key.weight[:k, -k:] = torch.eye(k)
        model.copy_index.weight.zero_()
        model.copy_index.weight[:k, :k] = 40.0 * torch.eye(k)
        model.copy_list_select.weight[2 * 1 + 0] = torch.tensor([30.0, 0.0, 0.0])  # in "x", after a comma: copy x
        model.copy_list_select.weight[2 * 3 + 0] = torch.tensor([0.0, 0.0, 30.0])  # another list: neither
        hidden = torch.zeros(1, 5, cfg.hidden_size)
        key = torch.tensor([[1, 1, 1, 1, 3]])
        model.copy_context = (key, torch.zeros_like(key, dtype=torch.bool), torch.tensor([[0, 1, 2, 3, 0]]))
        bias = model.copy_bias(hidden)
        values = number_values(tok)
        number = ~torch.isnan(values)
        best = [values[number][bias[0, j][number].argmax()].item() for j in range(4)]
        assert best == pytest.approx(x[0].tolist(), abs=0.015)
        assert bias[0, 4].abs().max() < 1e-3
        assert COPY_DIM >= k
        # generate's prefill asks for the last position's logits only: the context's last column.
        assert torch.equal(model.copy_bias(hidden[:, -2:]), bias[:, -2:])


def test_cached_generation_copies_as_the_whole_sequence_does():
    model, tok, cfg = _copy_model([_DESCRIPTION] * 3 + ["-0.5 0.3 0.9 0.2 -0.4 0.0 0.1"] * 20, vocab=500)
    with torch.no_grad():
        for p in (model.copy_list_select.weight, model.copy_index.weight):
            p.normal_(0, 3.0)
    image = model.config.image_token_id
    prompt = torch.tensor([[image] * model.config.image_seq_length + tok('{"node_count":3,"adjacency":[[0,1,0],[1,0,1],[0,1,0]],"x":[')["input_ids"]])
    pixels = torch.rand(1, 3, cfg.image_size, cfg.image_size)
    # Numbers and commas in turn, so that every step's choice is the copy head's.
    numbers = model.copy_is_number.nonzero().flatten().tolist()
    comma = tok.convert_tokens_to_ids(",")

    def allowed(_, ids):
        return [comma] if model.copy_is_number[ids[-1]] > 0 else numbers

    with torch.no_grad():
        out = model.generate(input_ids=prompt, pixel_values=pixels, max_new_tokens=12, min_new_tokens=12, do_sample=False,
                             prefix_allowed_tokens_fn=allowed)
        logits = model(input_ids=out, pixel_values=pixels).logits[0]
    new = out[0, prompt.shape[1]:]
    assert sum(model.copy_is_number[new] > 0) == 6
    # Every number generate chose step by step, from its cache, is the whole sequence's choice.
    for j, token in enumerate(new.tolist()):
        if token != comma:
            assert numbers[int(logits[prompt.shape[1] - 1 + j, numbers].argmax())] == token


def test_the_copy_loss_points_each_x_and_y_at_the_nearest_found_node_and_the_rest_at_neither():
    from types import SimpleNamespace

    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.training.pretrain import _copy_loss, list_numbers

    target = '{"node_count":3,"x":[-0.5,0.3,0.9],"y":[0.2,-0.4,0.9],"z":[0.0,0.1,0.2],"size":[0.1,0.1,0.1]}'
    tok = train_tokenizer([target] * 3, 300)
    answer = tok(target, add_special_tokens=False)["input_ids"]
    prompt = 2
    labels = torch.tensor([[-100] * prompt + answer])
    # Found: node 1 first, then node 0 (a little off); node 2 (0.9, 0.9) was missed; one token absent.
    tower = SimpleNamespace(node_x=torch.tensor([[0.3, -0.48, 0.0, -0.9]]), node_y=torch.tensor([[-0.41, 0.22, 0.0, 0.9]]),
                            node_present=torch.tensor([[True, True, False, False]]))
    want_select = torch.full(labels.shape, 2)
    want_token = {}
    for i, k, name, _ in list_numbers(tok, target):
        if name in ("x", "y") and k < 2:
            want_select[0, prompt + i - 1] = 0 if name == "x" else 1
            want_token[prompt + i - 1] = 1 - k
    assert len(want_token) == 4  # node 2 has no node token within reach: the language model writes it

    def loss(tokens):
        select = torch.nn.functional.one_hot(want_select, 3).float() * 30
        scores = torch.full((1, labels.shape[1], 4), -30.0)
        scores[..., 2:] = float("-inf")
        for q, j in tokens.items():
            scores[0, q, j] = 30.0
        model = SimpleNamespace(model=SimpleNamespace(vision_tower=tower), copy_first_image=(torch.tensor([0]), torch.tensor([True])),
                                copy_select_logits=select, copy_scores=scores)
        return float(_copy_loss(model, labels, [SimpleNamespace(target=target)], tok))

    assert loss(want_token) < 1e-3
    assert loss({q: 1 - j for q, j in want_token.items()}) > 10  # pointing at the other node costs


def test_the_tower_order_lists_found_nodes_in_the_towers_places_and_missed_ones_last():
    import numpy as np

    from sketch2minsurf.training.pretrain import tower_order

    truth = np.array([[-0.5, 0.5], [0.5, 0.52], [-0.5, -0.5], [0.5, -0.5]])
    # The tower lists node 1 before node 0 (0.02 apart in height), found node 2 0.04 off, missed
    # node 3, and found something 0.3 from every true node.
    found = np.array([[0.49, 0.5], [-0.5, 0.49], [0.0, 0.0], [-0.47, -0.52]])
    assert tower_order(truth, found) == [1, 0, 2, 3]
    assert tower_order(truth, found[[1, 0, 3]]) == [0, 1, 2, 3]
    assert tower_order(truth, np.zeros((0, 2))) == [0, 1, 2, 3]  # nothing found: the order given
    assert tower_order(truth[[2, 3, 0, 1]], found) == [3, 2, 0, 1]


def test_tower_order_targets_rewrite_camera_frame_answers_in_the_order_the_tower_found():
    from types import SimpleNamespace

    from sketch2minsurf.description import describe, reorder_description
    from sketch2minsurf.frames import reading_order
    from sketch2minsurf.skeleton import Skeleton
    from sketch2minsurf.training.data import Record
    from sketch2minsurf.training.pretrain import tower_order_targets

    gt = Skeleton([[0.5, 0.5, 0.0], [-0.5, 0.52, 0.0], [0.0, -0.5, 0.1]], [0.1, 0.1, 0.1], [(0, 1), (1, 2)], ["solid", "virtual"])

    class Tower:  # what NodeTokenResNet leaves behind: its peaks, present ones first in its order
        def __call__(self, pixel_values):
            self.calls = len(pixel_values)
            self.node_x = torch.tensor([[0.52, -0.5, 0.0, 0.0]] * self.calls)
            self.node_y = torch.tensor([[0.51, 0.5, -0.5, 0.0]] * self.calls)
            self.node_present = torch.tensor([[True, True, True, False]] * self.calls)

    tower = Tower()
    retarget = tower_order_targets(SimpleNamespace(model=SimpleNamespace(vision_tower=tower)))
    listed = gt.permuted(reading_order(gt.positions))  # as the datasets write it; the renders keep their own order
    camera, relative = (Record(v, "p", describe(listed, v), (), gt) for v in ("v4", "v1"))
    other = Record("other", "p", describe(gt.permuted([2, 0, 1]), "v4"), (), gt)  # any order the answer lists its nodes in
    pixels = {"pixel_values": torch.zeros(2, 3, 4, 4)}  # two pictures of one record: the first is read
    texts = retarget([camera, relative, other, Record("none", "p", "{}", (), None)], [pixels] * 4)
    assert tower.calls == 4
    # Reading order puts node 1 (0.52 high) first; the tower found node 0 first.
    assert json.loads(camera.target)["x"] == [-0.5, 0.5, 0.0]
    assert texts[0] == reorder_description(camera.target, [1, 0, 2]) and json.loads(texts[0])["x"] == [0.5, -0.5, 0.0]
    assert texts[2] == reorder_description(other.target, [1, 2, 0]) and json.loads(texts[2])["x"] == [0.5, -0.5, 0.0]
    assert [texts[1], texts[3]] == [relative.target, "{}"]  # the relative frame's origin node stays first
    assert (retarget.answers, retarget.rewritten) == (2, 2)


@pytest.mark.slow
def test_pretraining_with_node_tokens_saves_a_model_that_loads_and_reads_them(tiny_data, tmp_path):
    from safetensors.torch import load_file

    from sketch2minsurf.models.load import load_model
    from sketch2minsurf.training.pretrain import pretrain_tiny

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    model = {**tiny_model("fast_vlm"), "node_tokens": 5}
    pre = {"steps": 2, "vision_steps": 3, "vision_batch_size": 4, "batch_size": 2, "log_every": 1, "warmup_steps": 1}
    with pytest.raises(ValueError, match="node_tokens needs base_model.pretrain.heatmap_weight > 0"):
        pretrain_tiny(BaseModelParams.from_dict({"model": model, "pretrain": {**pre, "heatmap_weight": 0.0}}), recs, tmp_path / "no_heat",
                      progress=False)
    assert not (tmp_path / "no_heat").exists()
    summary = pretrain_tiny(BaseModelParams.from_dict({"model": model, "pretrain": pre}), recs, tmp_path / "nodes", progress=False)
    assert all(x["heatmap"] > 0 for x in summary["log"] if x["phase"] == "vision")
    # Every joint step's answers (camera frame, v4) went through the tower's order.
    assert summary["tower_order"]["answers"] == 2 * 2 >= summary["tower_order"]["rewritten"]
    weights = load_file(str(tmp_path / "nodes" / "model.safetensors"))
    assert {"model.vision_tower.heat_head.2.weight", "model.vision_tower.node_proj.weight", "copy_query.weight", "copy_values"} <= weights.keys()
    loaded, processor = load_model(tmp_path / "nodes")
    assert type(loaded.model.vision_tower).__name__ == "NodeTokenResNet"
    for k, v in loaded.state_dict().items():
        assert torch.equal(v, weights[k]), k
    # The processor's prompt holds the grid's 7 x 7 tokens and the 5 node tokens.
    text = processor.apply_chat_template([{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "x"}]}],
                                         add_generation_prompt=True)
    from PIL import Image

    enc = processor(images=[Image.new("RGB", (56, 56), "white")], text=[text], return_tensors="pt")
    image_id = loaded.config.image_token_id
    assert int((enc["input_ids"] == image_id).sum()) == 49 + 5 == loaded.config.image_seq_length
    with torch.no_grad():
        out = loaded(**enc)
    assert torch.isfinite(out.logits).all()
    # The tower alone on the test sets (benchmarks/node_detection.py).
    import json

    from benchmarks.node_detection import main

    assert main(["--model", str(tmp_path / "nodes"), "--dataset", str(ds), "--renders", str(renders), "--limit", "3",
                 "--file", "train.jsonl", "--out", str(tmp_path / "found.json")]) == 0
    assert main(["--model", str(tmp_path / "nodes"), "--dataset", str(ds), "--renders", str(renders)]) == 2  # no test sets there
    found = json.loads((tmp_path / "found.json").read_text())
    assert found and all(v["images"] == 3 and 0 <= v["count_right"] <= v["within_one"] <= 1 for v in found.values())
    assert all(v["at_its_token_tower_order"] <= v["true_nodes"] - v["missed"] and v["missed_near_another"] <= v["missed"]
               for v in found.values())


@pytest.mark.slow
def test_the_pointer_loss_points_each_number_at_its_node_token(tiny_data, tmp_path):
    import numpy as np

    from sketch2minsurf.training.pretrain import pretrain_tiny

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    model = {**tiny_model("fast_vlm"), "node_tokens": 5}
    pre = {"steps": 12, "vision_steps": 2, "vision_batch_size": 4, "batch_size": 2, "log_every": 1, "warmup_steps": 1,
           "heatmap_weight": 1.0, "pointer_weight": 1.0, "learning_rate": 1e-2}
    log = pretrain_tiny(BaseModelParams.from_dict({"model": model, "pretrain": pre}), recs, tmp_path / "m", progress=False)["log"]
    pointer = [e["pointer_loss"] for e in log if e["phase"] == "joint"]
    assert all(np.isfinite(pointer)) and pointer[0] > 0
    assert np.mean(pointer[-3:]) < pointer[0]  # the supervised heads learn to look at the node tokens
