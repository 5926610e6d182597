"""The S2MS loss: beta = 0 is the plain loss, the factor on a crafted batch, gradient accumulation."""

from __future__ import annotations

import pytest
import torch

from sketch2minsurf.description import parse
from sketch2minsurf.models.load import load_vlm
from sketch2minsurf.scoring import score_sample
from sketch2minsurf.training.data import S2MSCollator, load_ground_truth, load_records
from sketch2minsurf.training.s2ms_config import S2MSConfig
from sketch2minsurf.training.s2ms_trainer import S2MSTrainer


@pytest.fixture(scope="module")
def loaded(tiny_model_dir, tiny_data):
    ds, renders = tiny_data
    model, proc = load_vlm(tiny_model_dir, dtype="float32")
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    return model.eval(), proc, recs


def _trainer(model, proc, tmp_path, beta):
    args = S2MSConfig(output_dir=str(tmp_path), beta=beta, version="v4", report_to="none", use_cpu=True,
                      remove_unused_columns=False)
    return S2MSTrainer(model=model, args=args, processing_class=proc)


def _copying(model):
    """Make the language model predict its *input* token at every position, exactly.

    Attention and MLP outputs are zeroed, so the final hidden state is the normalised input
    embedding; with unit-norm embedding rows and the LM head equal to them, Cauchy-Schwarz makes
    the input token the unique argmax. The teacher-forced argmax over the target span is then
    the target shifted by one: the last prompt token ('\\n') and the description, which parses
    to the description's own skeleton.
    """
    lm = model.model.language_model
    with torch.no_grad():
        for layer in lm.layers:
            layer.self_attn.o_proj.weight.zero_()
            layer.mlp.down_proj.weight.zero_()
        emb = lm.embed_tokens.weight
        emb.copy_(torch.nn.functional.normalize(emb, dim=-1))
        model.lm_head.weight.copy_(emb)
        lm.norm.weight.fill_(1.0)
    return model


def test_beta_zero_equals_standard_loss(loaded, tmp_path):
    model, proc, recs = loaded
    batch = S2MSCollator(proc, 512)(recs[:3])
    tr = _trainer(model, proc, tmp_path, beta=0.0)
    with torch.no_grad():
        ours = tr.compute_loss(model, dict(batch))
        plain = model(**{k: v for k, v in batch.items() if k != "s2ms_gt"}).loss
        n = batch["labels"][:, 1:].ne(-100).sum()
        ours_n = tr.compute_loss(model, dict(batch), num_items_in_batch=n)
    torch.testing.assert_close(ours, plain)
    torch.testing.assert_close(ours_n, plain)
    assert tr.s2ms_stats["samples"] == 6  # both calls counted


def test_factor_on_crafted_batch(tiny_model_dir, tiny_data, tmp_path):
    ds, renders = tiny_data
    model, proc = load_vlm(tiny_model_dir, dtype="float32")
    model = _copying(model.eval())
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    a, b = recs[0], recs[1]
    # Sample 2 carries the ground truth of another subject: its decode (its own description) is
    # then only partly right, with a score known without the model.
    b_wrong = type(b)(b.id, b.prompt, b.target, b.images, a.gt)
    batch = S2MSCollator(proc, 512)([a, b_wrong])
    expected_acc = [score_sample(parse(r.target, "v4"), g).metrics["score"] for r, g in ((a, a.gt), (b, a.gt))]
    assert expected_acc[0] > 0.95 and expected_acc[1] < expected_acc[0] - 0.05
    beta = 1.6
    tr = _trainer(model, proc, tmp_path, beta=beta)
    with torch.no_grad():
        loss = tr.compute_loss(model, dict(batch))
        ce = []
        for r in (a, b_wrong):
            one = S2MSCollator(proc, 512)([r])
            n = one["labels"][:, 1:].ne(-100).sum()
            ce.append((model(**{k: v for k, v in one.items() if k != "s2ms_gt"}).loss * n, n))
    factors = [1 + beta * (1 - acc) for acc in expected_acc]
    want = (factors[0] * ce[0][0] + factors[1] * ce[1][0]) / (ce[0][1] + ce[1][1])
    torch.testing.assert_close(loss, want)
    assert tr.s2ms_stats["accuracy"] == pytest.approx(sum(expected_acc))
    assert tr.s2ms_stats["factor"] == pytest.approx(sum(factors))


def test_gradient_accumulation_equals_full_batch(loaded, tmp_path):
    """Micro-batches normalised by the accumulated token count sum to the full batch's gradient."""
    model, proc, recs = loaded
    tr = _trainer(model, proc, tmp_path, beta=0.5)
    collate = S2MSCollator(proc, 512)
    full = collate(recs[:4])
    micro = [collate(recs[:1]), collate(recs[1:4])]  # unequal sizes: a plain mean of means would differ
    n = sum(m["labels"][:, 1:].ne(-100).sum() for m in micro)
    params = [p for p in model.parameters() if p.requires_grad][:6]

    def grads(batches, num_items):
        model.zero_grad()
        for bt in batches:
            tr.compute_loss(model, dict(bt), num_items_in_batch=num_items).backward()
        return [p.grad.clone() for p in params]

    g_full = grads([full], full["labels"][:, 1:].ne(-100).sum())
    g_acc = grads(micro, n)
    for x, y in zip(g_full, g_acc):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-6)
    assert tr.loss_is_scaled_for_ga is True
