"""A byte-level BPE tokenizer trained here on the descriptions and prompts (``tokenizers``).

Decimal numbers (``-0.35``) and runs of at most four adjacency entries (``0,0,1,``) are
isolated pre-tokens, so each frequent value becomes one token and an adjacency row a few;
everything between them (keys, brackets, the prompt) is a free stretch where merges may cross
any character. Without the cap on runs, BPE learns whole rows (with the node count) as single,
rare tokens, and the model has to memorise rather than count. Train on the texts with their real
frequencies (the prompt once per record): the constant prompt then merges into a handful of
tokens instead of hundreds, which is what keeps CPU training affordable. The special tokens are the Qwen chat
and vision markers, so the tiny model reads the same sequence layout as a real Qwen2-VL.
"""

from __future__ import annotations

import re
from typing import Iterable

__all__ = ["SPECIAL_TOKENS", "CHAT_TEMPLATE", "train_tokenizer", "number_values", "list_key_codes"]

# Numbers, and adjacency entries in runs of up to four; see the module docstring.
_PIECES = r"-?\d+\.\d+|(?:[0-2],){1,4}"

SPECIAL_TOKENS = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
]

# Qwen's layout; the ShareGPT '<image>' tag and content lists of {"type": "image"} both become
# one vision block, which the processor then widens to the image's token count.
CHAT_TEMPLATE = (
    "{% for m in messages %}<|im_start|>{{ m['role'] }}\n"
    "{% if m['content'] is string %}"
    "{{ m['content'] | replace('<image>', '<|vision_start|><|image_pad|><|vision_end|>') }}"
    "{% else %}{% for c in m['content'] %}"
    "{% if c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% else %}{{ c['text'] }}{% endif %}{% endfor %}{% endif %}"
    "<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)


def train_tokenizer(texts: Iterable[str], vocab_size: int = 2048):
    """Train a BPE tokenizer on ``texts``; returns a ``PreTrainedTokenizerFast`` with the chat template."""
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE(unk_token=None, byte_fallback=False))
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(_PIECES), behavior="isolated"),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
    ])
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(list(texts), trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        bos_token=None,
        unk_token=None,
        extra_special_tokens={"image_token": "<|image_pad|>", "video_token": "<|video_pad|>"},
    )
    fast.chat_template = CHAT_TEMPLATE
    fast.model_max_length = 4096
    return fast


_DECIMAL = re.compile(r"-?\d+\.\d+")


def number_values(tokenizer):
    """``(vocabulary,)`` float tensor: the value of every token that is one decimal number
    (``0.47``, ``-0.6``), NaN for the others."""
    import torch

    vals = torch.full((len(tokenizer),), float("nan"))
    for token, i in tokenizer.get_vocab().items():
        text = tokenizer.convert_tokens_to_string([token])
        if _DECIMAL.fullmatch(text):
            vals[i] = float(text)
    return vals


# A key and its colon; the opening quote may sit in the token before.
_KEY = re.compile(r'"?([A-Za-z_][A-Za-z_0-9]*)"\s*:')


def list_key_codes(tokenizer):
    """``(vocabulary,)`` long tensor: the last description key a token's text holds
    (``],"x":[`` -> 1, ``"y"`` -> 2, any other key -> 3), 0 for tokens without one; the copy head
    reads the list in progress from it (``COPY_KEY_CODES`` in :mod:`.node_tokens`)."""
    import torch

    codes = torch.zeros(len(tokenizer), dtype=torch.long)
    for token, i in tokenizer.get_vocab().items():
        names = _KEY.findall(tokenizer.convert_tokens_to_string([token]))
        if names:
            codes[i] = {"x": 1, "y": 2}.get(names[-1], 3)
    return codes
