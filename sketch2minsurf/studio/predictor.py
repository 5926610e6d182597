"""The model side of the studio: one loaded model, one prediction at a time.

The model loads in a background thread at start-up (:meth:`Predictor.start`), so the page and the
decoder are usable at once; ``/api/health`` says when it is ready. A prediction is the same chain
as ``s2ms predict`` (the image checked, the training's prompt, generation under the version's
description grammar, the text parsed and written by ``write_prediction``); it runs in a thread
with a lock around the model, since one model cannot serve two ``generate`` calls at once.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

__all__ = ["Predictor", "ModelUnavailable", "NO_MODEL_HINT"]

#: The page's one line when no model is loaded.
NO_MODEL_HINT = "No trained model: run `bash scripts/repro.sh` to train one, then start the studio again (editing and decoding work meanwhile)."


class ModelUnavailable(RuntimeError):
    """No model configured, still loading, or it failed to load (the reason is the message)."""


class Predictor:
    def __init__(self, model: Path | None, adapter: Path | None, version: str, max_new_tokens: int, max_nodes: int):
        self.model_dir, self.adapter_dir = model, adapter
        self.version, self.max_new_tokens, self.max_nodes = version, max_new_tokens, max_nodes
        self.state = "none" if model is None else "loading"
        self.error: str | None = None
        self._loaded: tuple[Any, Any, Any, str] | None = None
        self._ready = threading.Event()
        self._lock = threading.Lock()

    @property
    def name(self) -> str | None:
        """What ``/api/health`` calls the model: base model folder name, with the adapter's."""
        if self.model_dir is None:
            return None
        return self.model_dir.name + (f" + {self.adapter_dir}" if self.adapter_dir else "")

    def start(self) -> None:
        if self.model_dir is None:
            self._ready.set()
            return
        threading.Thread(target=self._load, name="s2ms-model-load", daemon=True).start()

    def _load(self) -> None:
        try:
            from sketch2minsurf.description import get_version
            from sketch2minsurf.evaluation.cli import resolve_adapter
            from sketch2minsurf.evaluation.generate import token_grammar
            from sketch2minsurf.grammar import GrammarLimits
            from sketch2minsurf.models.load import load_model
            from sketch2minsurf.prompts import get_prompt
            from transformers.utils import logging as hf_logging

            hf_logging.disable_progress_bar()
            spec = get_version(self.version)
            adapter, trained_prompt = resolve_adapter(self.adapter_dir)
            net, proc = load_model(self.model_dir, adapter)
            grammar = token_grammar(proc, self.version, GrammarLimits(max_nodes=self.max_nodes))
            self._loaded = (net, proc, grammar, get_prompt(trained_prompt or spec.prompt))
            self.state = "ready"
        except Exception as e:  # any failure is reported on the page; the studio keeps serving
            self.error = " ".join(f"{self.model_dir}: the model did not load ({type(e).__name__}: {e})".split())[:300]
            self.state = "error"
        finally:
            self._ready.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._ready.wait(timeout)

    def predict(self, image: Path, out: Path) -> dict[str, Any]:
        """``{"text", "status", "skeleton"}`` for the sketch ``image``; writes ``description.txt``
        and ``skeleton.json`` into ``out``. ``ValueError`` for a bad image or output that does not
        parse, :class:`ModelUnavailable` when there is no model."""
        from sketch2minsurf.evaluation.cli import check_image, write_prediction

        check_image(image)  # before waiting on the model: a bad upload is answered at once
        if self.state == "none":
            raise ModelUnavailable(NO_MODEL_HINT)
        if self.state == "loading":
            raise ModelUnavailable("the model is still loading; try again in a moment")
        if self.state == "error" or self._loaded is None:
            raise ModelUnavailable(self.error or "the model did not load")
        from sketch2minsurf.evaluation.generate import generate_texts
        from sketch2minsurf.training.data import Record

        net, proc, grammar, prompt = self._loaded
        rec = Record("studio", prompt, "", (image.resolve(),), None)
        with self._lock:
            text = generate_texts(net, proc, [rec], batch_size=1, max_new_tokens=self.max_new_tokens,
                                  progress=False, grammar=grammar)[0][0]
        res = write_prediction(text, self.version, out)
        return {"text": text, "status": res["status"], "skeleton": res["skeleton"].to_dict()}
