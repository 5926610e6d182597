"""Load dataset folders with LLaMA-Factory's own reader and converter, as its training would.

Run with the Python of an environment that has LLaMA-Factory (it pins transformers <= 5.6, so
it lives beside this project's, see ``scripts/llamafactory_env.sh``)::

    .lf-venv/bin/python scripts/llamafactory_check.py data/datasets/v1 data/datasets/v2 ...

For every entry of each folder's ``dataset_info.json`` it runs LLaMA-Factory's
``get_dataset_list`` (the entry as LLaMA-Factory parses it) and ``_load_single_dataset`` (its
``datasets`` reader and the ShareGPT converter), with ``dataset_dir`` and ``media_dir`` the
version folder, and checks every converted example: one user turn and one assistant answer,
as many ``<image>`` tags as images, every image resolved to a file. It prints one JSON line
(entries, records, images per folder) and exits 1 naming the first entry that fails. Nothing
of this project is imported: the check sees what LLaMA-Factory sees.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _audio_placeholder() -> None:
    """LLaMA-Factory imports torchaudio at the top of its multimodal module, for audio inputs
    only; where no torchaudio build matches the installed torch (a CPU torch newer than the last
    torchaudio wheel), a module that fails on first use stands in: these datasets hold no audio."""
    try:
        import torchaudio  # noqa: F401
    except (ImportError, OSError):
        import importlib.machinery
        import types

        mod = types.ModuleType("torchaudio")
        mod.__spec__ = importlib.machinery.ModuleSpec("torchaudio", None)  # find_spec() reads it

        def missing(name: str):
            raise AttributeError(f"torchaudio.{name}: torchaudio is not installed in this environment (audio is not checked)")

        mod.__getattr__ = missing
        sys.modules["torchaudio"] = mod
        print("llamafactory_check: no usable torchaudio; audio support left out", file=sys.stderr)


def check_folder(folder: Path, scratch: Path) -> dict:
    from llamafactory.data.loader import _load_single_dataset
    from llamafactory.data.parser import get_dataset_list
    from llamafactory.hparams import DataArguments, ModelArguments
    from transformers import Seq2SeqTrainingArguments

    info = json.loads((folder / "dataset_info.json").read_text())
    data_args = DataArguments(dataset_dir=str(folder), media_dir=str(folder), preprocessing_num_workers=None)
    # The datasets cache goes to scratch: the dataset folder is a DVC output and stays as built.
    model_args = ModelArguments(model_name_or_path="unused", cache_dir=str(scratch / "cache"))
    training_args = Seq2SeqTrainingArguments(output_dir=str(scratch / "out"), report_to="none")
    summary = {"entries": 0, "records": 0, "images": 0}
    for attr in get_dataset_list(sorted(info), str(folder)):
        ds = _load_single_dataset(attr, model_args, data_args, training_args)
        for k, ex in enumerate(ds):
            where = f"{folder}/{attr.dataset_name} record {k}"
            prompt, response = ex["_prompt"], ex["_response"]
            if len(prompt) != 1 or prompt[0]["role"] != "user" or len(response) != 1 or response[0]["role"] != "assistant":
                raise SystemExit(f"{where}: not one user turn and one assistant answer after conversion")
            images = ex["_images"] or []
            if prompt[0]["content"].count("<image>") != len(images) or not images:
                raise SystemExit(f"{where}: {prompt[0]['content'].count('<image>')} <image> tags for {len(images)} images")
            missing = [im for im in images if not os.path.isfile(im)]
            if missing:
                raise SystemExit(f"{where}: image {missing[0]} did not resolve (media_dir {folder})")
            summary["images"] += len(images)
        summary["entries"] += 1
        summary["records"] += len(ds)
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path, help="dataset folders holding dataset_info.json")
    a = ap.parse_args(argv)
    import tempfile

    _audio_placeholder()
    report = {}
    for folder in a.folders:
        if not (folder / "dataset_info.json").is_file():
            print(f"{folder}: no dataset_info.json; give a dataset folder (data/datasets/vN)", file=sys.stderr)
            return 2
        with tempfile.TemporaryDirectory(prefix="s2ms-lf-") as scratch:
            report[str(folder)] = check_folder(folder.resolve(), Path(scratch))
    import llamafactory

    print(json.dumps({"llamafactory": llamafactory.__version__, "folders": report}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
