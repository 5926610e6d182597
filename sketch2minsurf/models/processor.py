"""A Qwen2-VL processor without the video side.

``Qwen2VLProcessor`` insists on a video processor, and the one transformers ships needs
torchvision, which cannot be installed next to this project's torch. The subclass below takes
an image processor and a tokenizer only; ``AutoProcessor`` would then load the tokenizer alone,
so a saved tiny model records this class's name and is loaded with it (see ``load.py``).
"""

from __future__ import annotations

from transformers import Qwen2VLProcessor
from transformers.processing_utils import ProcessorMixin

__all__ = ["S2MSVLProcessor"]


class S2MSVLProcessor(Qwen2VLProcessor):
    """Images and text for Qwen2-VL / Qwen2.5-VL style models; no videos."""

    def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
        self.image_token = getattr(tokenizer, "image_token", None) or "<|image_pad|>"
        self.video_token = getattr(tokenizer, "video_token", None) or "<|video_pad|>"
        self.image_token_id = tokenizer.convert_tokens_to_ids(self.image_token)
        self.video_token_id = tokenizer.convert_tokens_to_ids(self.video_token)
        # Skip Qwen2VLProcessor.__init__: it would forward a video_processor slot.
        ProcessorMixin.__init__(self, image_processor, tokenizer, chat_template=chat_template)
