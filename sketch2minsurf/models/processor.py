"""A Qwen2-VL processor without the video side, with optional coordinate channels.

``Qwen2VLProcessor`` insists on a video processor, and the one transformers ships needs
torchvision, which cannot be installed next to this project's torch. The subclass below takes
an image processor and a tokenizer only; ``AutoProcessor`` would then load the tokenizer alone,
so the loader builds such a class for the folder's stock processor (``hub.videoless``); the
saved folder names the stock class (``hub.save_processor``).

``coordinate_channels`` (off unless asked for; the tiny model turns it on) replaces an image's
colour by its luminance in the red channel and the pixel's horizontal and vertical position
(linear ramps, 0 at the left / top edge, 255 at the right / bottom) in green and blue. The
Qwen vision towers have no absolute position embedding (2-D rotary attention sees relative
offsets only), so on a white background a token cannot know where in the picture it lies; the
ramps give every patch its place, the CoordConv remedy. The renders are grey, so the luminance
loses nothing. The flag is saved with the processor, so a loaded model sees what it was trained
on; a real Qwen folder read through this class keeps its colours.
"""

from __future__ import annotations

from functools import lru_cache

from transformers import Qwen2VLProcessor
from transformers.processing_utils import ProcessorMixin

__all__ = ["S2MSVLProcessor", "with_coordinates", "as_coordinate_images"]


@lru_cache(maxsize=8)
def _ramps(width: int, height: int):
    import numpy as np

    x = np.broadcast_to(np.linspace(0, 255, width, dtype=np.float32)[None, :], (height, width))
    y = np.broadcast_to(np.linspace(0, 255, height, dtype=np.float32)[:, None], (height, width))
    return np.rint(x).astype(np.uint8), np.rint(y).astype(np.uint8)


def with_coordinates(image):
    """An RGB image: luminance of ``image`` (a PIL image) in R, x and y ramps in G and B."""
    import numpy as np
    from PIL import Image

    lum = np.asarray(image.convert("L"))
    gx, gy = _ramps(lum.shape[1], lum.shape[0])
    return Image.fromarray(np.stack([lum, gx, gy], axis=-1), mode="RGB")


def as_coordinate_images(images) -> list:
    """Every image of ``images`` (PIL images or arrays, one or a list) through :func:`with_coordinates`."""
    from PIL import Image
    from transformers.image_utils import make_flat_list_of_images

    return [with_coordinates(im if isinstance(im, Image.Image) else Image.fromarray(_as_uint8_hwc(im)))
            for im in make_flat_list_of_images(images)]


def _as_uint8_hwc(array):
    import numpy as np

    a = np.asarray(array)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = a.transpose(1, 2, 0)
    if a.dtype != np.uint8:
        a = np.clip(a * 255.0 if a.max() <= 1.0 else a, 0, 255).astype(np.uint8)
    return a.squeeze(-1) if a.ndim == 3 and a.shape[-1] == 1 else a


class S2MSVLProcessor(Qwen2VLProcessor):
    """Images and text for Qwen2-VL / Qwen2.5-VL style models; no videos."""

    def __init__(self, image_processor=None, tokenizer=None, chat_template=None, coordinate_channels: bool = False, **kwargs):
        self.image_token = getattr(tokenizer, "image_token", None) or "<|image_pad|>"
        self.video_token = getattr(tokenizer, "video_token", None) or "<|video_pad|>"
        self.image_token_id = tokenizer.convert_tokens_to_ids(self.image_token)
        self.video_token_id = tokenizer.convert_tokens_to_ids(self.video_token)
        self.coordinate_channels = bool(coordinate_channels)
        # Skip Qwen2VLProcessor.__init__: it would forward a video_processor slot.
        ProcessorMixin.__init__(self, image_processor, tokenizer, chat_template=chat_template)

    def __call__(self, images=None, text=None, **kwargs):
        if self.coordinate_channels and images is not None:
            images = as_coordinate_images(images)
        return super().__call__(images=images, text=text, **kwargs)
