"""Image tokens that are the detected nodes: fast_vlm's ResNet with a node heatmap and one token per node.

The default tower's image tokens are the cells of its last stage (7 x 7 at 224 pixels). From them
the language model has to find out how many nodes there are and where the k-th one lies, and it
does neither well: it writes the node counts the tower's shapes suggest and coordinates near the
training mean (docs/learning-check.md). A node heatmap on the ResNet's stride-8 stage counts
better than the cells and places every node to a fraction of its 8-pixel cell.

``model.node_tokens = K`` (``K > 0``) makes the tower emit, after the usual grid tokens, ``K``
node tokens: the heatmap's ``K`` strongest local maxima, those above ``node_threshold`` first and
in the description's reading order (:func:`sketch2minsurf.frames.reading_order` on their
positions), the rest marked absent. Each node token is a linear map of

- the stride-8 and the last stage's features at the peak (what the node looks like, where its
  tubes go),
- its camera x and y (the cell centre moved by the heat's centroid over the 3 x 3 cells around
  the peak) with sine and cosine features of them,
- its heat and whether it is present,
- the number of present nodes as a one-hot (the same in every node token) and the token's own
  place in the reading order as a one-hot,

so the language model's node count is the count the heatmap found, and the ``i``-th node it writes
is the ``i``-th node token. The architecture stays transformers' ``FastVlmForConditionalGeneration``
(the tower is a ``ResNetModel`` subclass whose output has ``grid ** 2 + K`` token columns), with
``s2ms_node_tokens`` and ``s2ms_node_threshold`` in the vision config; plain ``transformers``
cannot load such a folder (its stock ResNet has no node tokens), :func:`~.load.load_vlm` can.

Whether a point along a tube is a node (a junction, an end, a kink in a loop) depends on the
whole tube, and the stride-8 stage sees about a quarter of the picture. With
``model.heat_context`` (``s2ms_heat_context``) the heatmap head reads the stride-8 features plus
the last stage's, projected by a 1 x 1 convolution and upsampled: a feature pyramid's top-down
path (the tower's own count on sketches 0.44 -> 0.52, on scans 0.38 -> 0.46, docs/learning-check.md).

**The copy head** (``model.node_copy``, ``s2ms_node_copy``). The node tokens hold every node's
x and y to a fraction of a cell, and the language model, left to itself, still writes
coordinates near the training mean: attending to the right node token is easy (a pointer loss
learns it), turning its features into the right one of some 400 number tokens is what fails.
So the output layer gets a pointer-generator's copy path (See et al., 2017): at every position a
query from the language model's last hidden state attends over the present node tokens (keys
from their features, which include their place in the reading order), a 3-way selector says
whether the next token is that node's x, its y or neither, and every number token's logit is
lowered by ``scale * (selected weight) * (its value - the attended coordinate)^2``. Numbers are
single tokens (the tokenizer isolates them), so the copy is one token: the nearest value to the
attended coordinate. Query, key, selector and scale learn from the language model's loss and,
in pretraining, from a loss that tells the selector where an x or a y comes and the attention
which node token holds it (``_copy_loss`` in :mod:`sketch2minsurf.training.pretrain`; without
it the selector shuts the copy off before the attention has learnt anything). The picture's
nodes are kept from the prefill, so generation (with its cache) copies at every step. z and
size are the language model's own.

Which list a number belongs to and its place in that list are not left to the language model's
hidden state either. A tiny language model that has just written a comma does not know reliably
whether it is inside ``"x"``, ``"y"`` or ``"z"``, nor how many entries the list holds, so the
head also reads the description's own structure from the tokens written so far: the key of the list in progress
(``"x"``, ``"y"``, another key or none yet, from ``copy_key_codes``, each token's last key) with
whether the current token is a number adds a learnt row of selector logits, and the number of
numbers written since that key (the index of the next entry) a learnt vector to the query, which
the node tokens' place one-hots in the keys can match. Both are counted by the same cumulative
sums over the training sequence and carried from step to step in generation. It did not bring
x's error down to y's (docs/learning-check.md): teacher forcing runs in the truth's node order,
which differs from the tower's for about a fifth of the nodes, and there the copy by place is
far off in x (0.49) and close in y (0.11), so the language model's loss teaches the selector to
distrust x.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["NODE_COUNT_CLASSES", "HEAT_STAGE", "COPY_DIM", "COPY_KEY_CODES", "node_tokens_of", "node_copy_of", "node_token_model_class", "NodeTokenResNet",
           "make_heat_head"]

#: One-hot classes of the node count in every node token (0 .. 16; more are clipped to 16).
NODE_COUNT_CLASSES = 17
#: Index into the ResNet encoder's hidden states (embedding, stage 1, stage 2, ...) of the stage the
#: heatmap reads by default: the stride-8 one (``s2ms_heat_stage``, models/tiny.py's ``heat_stride``).
HEAT_STAGE = 2
_FREQS = (1.0, 2.0, 4.0, 8.0)
#: Width of the copy head's queries and keys.
COPY_DIM = 32
#: How much the list context's embeddings are scaled up. Adam moves every weight by about the
#: learning rate a step, so in the joint phase's 800 steps an embedding row alone reaches about
#: one logit (measured: 0.3-0.5 at the gain of 1, and the selector's "x" stayed at 0.1); the
#: selector needs several.
_CONTEXT_GAIN = 8.0
#: The list keys the copy head tells apart (:func:`sketch2minsurf.models.tokenizer.list_key_codes`):
#: 0 none yet, 1 ``"x"``, 2 ``"y"``, 3 any other key.
COPY_KEY_CODES = 4
#: The copy head's starting sharpness, ``1 / (2 sigma^2)`` with sigma = 0.03: a candidate 0.1
#: from the copied coordinate starts 5.6 logits down, so the copy outweighs the language model's
#: own preference for the commonest values as soon as the head points at the right node.
_COPY_SCALE = 1.0 / (2 * 0.03 ** 2)


def node_tokens_of(config) -> int:
    """``K`` of a FastVLM config (0 for every other model)."""
    vision = getattr(config, "vision_config", None)
    return int(getattr(vision, "s2ms_node_tokens", 0) or 0)


def node_copy_of(config) -> bool:
    """Whether a FastVLM config's model copies node token coordinates into its numbers (``s2ms_node_copy``)."""
    return bool(node_tokens_of(config) and getattr(config.vision_config, "s2ms_node_copy", False))


def make_heat_head(channels: int):
    """3 x 3 conv, ReLU, 1 x 1 conv to one logit per cell, starting at a prior of about 0.1 (CenterNet's start)."""
    import torch

    head = torch.nn.Sequential(torch.nn.Conv2d(channels, channels, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(channels, 1, 1))
    torch.nn.init.constant_(head[2].bias, -2.2)
    return head


def _make_classes():
    import torch
    import torch.nn.functional as F
    from transformers import FastVlmForConditionalGeneration, ResNetModel
    from transformers.modeling_outputs import BaseModelOutputWithPoolingAndNoAttention

    from sketch2minsurf.frames import reading_order

    class NodeTokenResNet(ResNetModel):
        """The ResNet tower plus its heatmap head and the node tokens (module docstring)."""

        def __init__(self, config):
            super().__init__(config)
            self.node_tokens = int(config.s2ms_node_tokens)
            self.node_threshold = float(getattr(config, "s2ms_node_threshold", 0.4))
            # Folders written before the stride was a setting read the stride-8 stage.
            self.heat_stage = int(getattr(config, "s2ms_heat_stage", HEAT_STAGE))
            fine, last = config.hidden_sizes[self.heat_stage - 1], config.hidden_sizes[-1]
            self.heat_head = make_heat_head(fine)
            # What is a node along a tube depends on the whole tube; the stride-8 stage sees ~1/4 of the picture.
            self.heat_context = torch.nn.Conv2d(last, fine, 1) if getattr(config, "s2ms_heat_context", False) else None
            width = fine + last + 2 + 4 * len(_FREQS) + 2 + NODE_COUNT_CLASSES + self.node_tokens
            self.node_proj = torch.nn.Linear(width, last)

        def forward(self, pixel_values, output_hidden_states=None, return_dict=None, **kwargs):
            encoded = self.encoder(self.embedder(pixel_values), output_hidden_states=True, return_dict=True)
            grid = encoded.last_hidden_state
            fine = encoded.hidden_states[self.heat_stage]
            if self.heat_context is None:
                self.heat_logits = self.heat_head(fine)
            else:
                self.heat_logits = self.heat_head(fine + F.interpolate(self.heat_context(grid), size=fine.shape[-2:], mode="nearest"))
            nodes = self.node_features(self.heat_logits, fine, grid)
            # What the copy head reads at every later step of a generation (the picture is seen once).
            self.copy_nodes = (nodes, self.node_x, self.node_y, self.node_present)
            tokens = torch.cat([grid.flatten(2), self.node_proj(nodes).transpose(1, 2)], dim=2)[:, :, None, :]
            return BaseModelOutputWithPoolingAndNoAttention(
                last_hidden_state=tokens, pooler_output=self.pooler(grid),
                hidden_states=encoded.hidden_states if output_hidden_states else None)

        def detect(self, heat_logits):
            """``(x, y, heat, present, cell)``, each ``(images, K)``: the peaks, present ones first in reading order."""
            heat = torch.sigmoid(heat_logits.detach())
            b, _, h, w = heat.shape
            k = min(self.node_tokens, h * w)
            peaks = heat * (heat == F.max_pool2d(heat, 3, 1, 1))
            score, cell = peaks.flatten(1).topk(k, dim=1)
            near = F.unfold(heat, 3, padding=1).gather(2, cell[:, None, :].expand(-1, 9, -1))
            step = torch.tensor([-1.0, 0.0, 1.0])
            total = near.sum(1).clamp_min(1e-6)
            d_row = (near * step.repeat_interleave(3)[:, None]).sum(1) / total
            d_col = (near * step.repeat(3)[:, None]).sum(1) / total
            x = ((cell % w).float() + 0.5 + d_col) / w * 2.0 - 1.0
            y = 1.0 - ((cell // w).float() + 0.5 + d_row) / h * 2.0
            present = score > self.node_threshold
            order = []
            for i in range(b):
                on = torch.nonzero(present[i]).flatten().tolist()
                pos = np.stack([x[i, on].numpy(), y[i, on].numpy(), np.zeros(len(on))], 1) if on else np.zeros((0, 3))
                order.append([on[j] for j in reading_order(pos)] + torch.nonzero(~present[i]).flatten().tolist())
            order = torch.tensor(order, dtype=torch.long)
            return tuple(t.gather(1, order) for t in (x, y, score, present, cell))

        def node_features(self, heat_logits, fine, grid):
            x, y, score, present, cell = self.detect(heat_logits)
            self.node_x, self.node_y, self.node_present = x, y, present
            b, k = x.shape
            on = present.float()[..., None]
            at_fine = fine.flatten(2).gather(2, cell[:, None, :].expand(-1, fine.shape[1], -1)).transpose(1, 2)
            h, w = fine.shape[-2:]
            gh, gw = grid.shape[-2:]
            coarse = (cell // w) * gh // h * gw + (cell % w) * gw // w
            at_grid = grid.flatten(2).gather(2, coarse[:, None, :].expand(-1, grid.shape[1], -1)).transpose(1, 2)
            waves = [f(np.pi * q * v) for q in _FREQS for v in (x, y) for f in (torch.sin, torch.cos)]
            where = torch.stack([x, y, *waves], dim=2)
            count = F.one_hot(present.sum(1).clamp(max=NODE_COUNT_CLASSES - 1), NODE_COUNT_CLASSES).float()
            place = torch.eye(k)[None].expand(b, -1, -1)
            parts = [at_fine * on, at_grid * on, where * on, score[..., None] * on, on, count[:, None, :].expand(-1, k, -1), place]
            return torch.cat(parts, dim=2)

    class NodeTokenFastVlm(FastVlmForConditionalGeneration):
        """FastVLM with :class:`NodeTokenResNet` as its vision tower and, with ``s2ms_node_copy``,
        the copy head on its output layer (module docstring)."""

        def __init__(self, config):
            super().__init__(config)
            tower = NodeTokenResNet(config.vision_config)
            self.model.vision_tower = tower
            self.node_copy = node_copy_of(config)
            if self.node_copy:
                width = config.text_config.hidden_size
                self.copy_query = torch.nn.Linear(width, COPY_DIM)
                self.copy_key = torch.nn.Linear(tower.node_proj.in_features, COPY_DIM)
                self.copy_select = torch.nn.Linear(width, 3)
                with torch.no_grad():  # "neither" at first: the copy path opens as its supervision says where
                    self.copy_select.bias.copy_(torch.tensor([-4.0, -4.0, 0.0]))
                self.copy_log_scale = torch.nn.Parameter(torch.tensor(float(np.log(_COPY_SCALE))))
                # The value of every vocabulary token that is one decimal number, 0 elsewhere, and
                # which ones those are: written with the weights, since they follow the tokenizer.
                vocab = config.text_config.vocab_size
                self.register_buffer("copy_values", torch.zeros(vocab))
                self.register_buffer("copy_is_number", torch.zeros(vocab))
                # Folders saved before the list context existed have no s2ms_copy_context (nor its weights).
                self.list_aware = bool(getattr(config.vision_config, "s2ms_copy_context", False))
                if self.list_aware:
                    self.register_buffer("copy_key_codes", torch.zeros(vocab, dtype=torch.long))
                    # Start at no effect: the structure adds what the copy loss finds it worth.
                    self.copy_list_select = torch.nn.Embedding(2 * COPY_KEY_CODES, 3)
                    self.copy_index = torch.nn.Embedding(tower.node_tokens + 1, COPY_DIM)
                    torch.nn.init.zeros_(self.copy_list_select.weight)
                    torch.nn.init.zeros_(self.copy_index.weight)
                self.lm_head.register_forward_hook(self._add_copy)

        def set_number_values(self, values, key_codes=None):
            """``values``: ``(vocabulary,)``, each token's decimal value, NaN for the other tokens;
            ``key_codes``: each token's list key (:func:`~sketch2minsurf.models.tokenizer.list_key_codes`)."""
            with torch.no_grad():
                number = ~torch.isnan(values)
                self.copy_values.copy_(torch.where(number, values, 0.0))
                self.copy_is_number.copy_(number.float())
                if key_codes is not None and self.list_aware:
                    self.copy_key_codes.copy_(key_codes)

        def select_rows(self, keep):
            """Keep the copy state of batch rows ``keep`` only, as generation does with its cache
            when the rows that have ended leave the batch (the pictures' nodes stay: rows index them)."""
            keep = torch.as_tensor(keep, dtype=torch.long)
            for name in ("copy_first_image", "copy_carry"):
                state = getattr(self, name, None)
                if state is not None:
                    setattr(self, name, tuple(t[keep] for t in state))

        def list_context(self, input_ids, fresh: bool):
            """``(key, is_number, index)``, each ``(batch, positions)``: the key of the list each
            position is in, whether its token is a number, and how many numbers that list holds up
            to it; continued from the last call's end unless ``fresh`` (a new sequence)."""
            b, t = input_ids.shape
            carry = getattr(self, "copy_carry", None)
            if fresh or carry is None or len(carry[0]) != b:
                carry = (torch.zeros(b, dtype=torch.long, device=input_ids.device),) * 2
            codes = torch.cat([carry[0][:, None], self.copy_key_codes[input_ids]], 1)
            number = self.copy_is_number[input_ids] > 0
            steps = torch.arange(t + 1, device=input_ids.device).expand(b, -1)
            last = torch.where(codes != 0, steps, 0).cummax(1).values
            key = codes.gather(1, last)
            seen = torch.cat([carry[1][:, None], number.long()], 1).cumsum(1)
            index = seen - torch.where(last > 0, seen.gather(1, last), 0)
            self.copy_carry = (key[:, -1], index[:, -1])
            return key[:, 1:], number, index[:, 1:]

        def forward(self, input_ids=None, pixel_values=None, **kwargs):
            if self.node_copy and pixel_values is not None:
                # A record may hold several pictures (a line drawing beside its shaded view, one
                # camera): its numbers copy from its first. Kept for the cached steps that follow.
                self.copy_first_image = None
                if input_ids is not None:
                    per_image = self.config.image_seq_length
                    images = (input_ids == self.config.image_token_id).sum(1) // per_image
                    self.copy_first_image = (images.cumsum(0) - images, images > 0)
            if self.node_copy and self.list_aware and input_ids is not None:
                cache = kwargs.get("cache", kwargs.get("past_key_values"))
                fresh = pixel_values is not None or cache is None or not cache.get_seq_length()
                self.copy_context = self.list_context(input_ids, fresh)
            return super().forward(input_ids=input_ids, pixel_values=pixel_values, **kwargs)

        def copy_bias(self, hidden):
            """``(batch, positions, vocabulary)`` added to the logits, or None without a picture in view."""
            nodes = getattr(self.model.vision_tower, "copy_nodes", None)
            first = getattr(self, "copy_first_image", None)
            if nodes is None or first is None or len(first[0]) != hidden.shape[0]:
                return None
            index, seen = first
            feats, x, y, present = (t[index.clamp(max=len(t) - 1)] for t in nodes)
            present = present & seen[:, None]
            query, select = self.copy_query(hidden), self.copy_select(hidden)
            context = getattr(self, "copy_context", None)
            # generate's prefill computes the logits of the last position only (logits_to_keep).
            if context is not None and context[0].shape[0] == hidden.shape[0] and context[0].shape[1] >= hidden.shape[1]:
                key, number, index = (c[:, c.shape[1] - hidden.shape[1]:] for c in context)
                select = select + _CONTEXT_GAIN * self.copy_list_select(2 * key + number.long())
                query = query + _CONTEXT_GAIN * self.copy_index(index.clamp(max=self.copy_index.num_embeddings - 1))
            scores = query @ self.copy_key(feats).transpose(1, 2) / COPY_DIM ** 0.5
            # Kept for the pretraining's copy loss (training/pretrain.py), which supervises both.
            self.copy_scores = scores.masked_fill(~present[:, None, :], float("-inf"))
            self.copy_select_logits = select
            att = torch.softmax(self.copy_scores, dim=-1).nan_to_num(0.0)
            selection = torch.softmax(self.copy_select_logits, dim=-1)
            values = self.copy_values
            far = sum(selection[..., i, None] * (values - (att @ c[..., None].to(att.dtype))) ** 2 for i, c in enumerate((x, y)))
            return -self.copy_log_scale.exp() * far * self.copy_is_number

        def _add_copy(self, module, inputs, logits):
            bias = self.copy_bias(inputs[0])
            return logits if bias is None else logits + bias.to(logits.dtype)

    return NodeTokenResNet, NodeTokenFastVlm


@functools.cache
def _classes():
    return _make_classes()


def node_token_model_class():
    """The ``FastVlmForConditionalGeneration`` subclass whose tower emits node tokens."""
    return _classes()[1]


def __getattr__(name):
    if name == "NodeTokenResNet":
        return _classes()[0]
    raise AttributeError(name)
