"""``s2ms predict``: one sketch to a description, a skeleton and (optionally) a surface; and
``s2ms learning-check``: does a trained model read the sketch (:mod:`.learning_check`).

Registered on the main app by ``sketch2minsurf.cli``; torch and the model load only when a
command runs. The model is a base model folder plus, optionally, a LoRA adapter folder or a
training folder (its ``train.json`` names the adapter). With ``-o OUT`` the command writes
``description.txt`` (the raw model output), ``skeleton.json`` (camera frame, or the version's
relative frame for v1/v2) and, with ``--decode``, the decoder's ``surface.ply``, ``solid.ply``
and ``report.json`` (a skeleton the decoder refuses is repaired first, the changes listed under
``repair`` in the report; ``--no-repair`` refuses it instead); without ``-o`` it prints the
skeleton JSON. Generation follows the version's description grammar unless ``--free`` is given
(see :mod:`sketch2minsurf.grammar`). Bad input, or model output
that does not parse, is one ``error: ...`` line and exit status 2.

``s2ms learning-check`` prints its report (JSON) and exits 0 when every condition of the pass
rule holds; when one fails it exits 1, after one line on stderr naming each failed condition
with its numbers (:func:`failed_criteria`), so a script or CI job cannot take a failed check
for a passed one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

__all__ = ["predict_command", "learning_check_command", "write_prediction", "failed_criteria", "check_image", "resolve_adapter",
           "MAX_IMAGE_PIXELS"]

#: Largest sketch read (pixels), checked from the header before any pixel is decoded; the
#: datasets' images are 750 x 750.
MAX_IMAGE_PIXELS = 4096 * 4096


def _fail(message: str) -> None:
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(2)


def resolve_adapter(path: Optional[Path]) -> tuple[Optional[Path], Optional[str]]:
    """``(adapter folder, prompt override)``: an adapter folder, or what a training folder's ``train.json`` names."""
    if path is None:
        return None, None
    if (path / "train.json").is_file():
        from .generate import load_training

        info = load_training(path)
        return info.adapter, info.prompt
    if not (path / "adapter_config.json").is_file():
        raise ValueError(f"{path}: neither a LoRA adapter folder (adapter_config.json) nor a training folder (train.json)")
    return path, None


def _check_out_dir(out: Path) -> None:
    """``ValueError`` unless ``out`` is, or can become, a writable folder."""
    import os

    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder; -o takes an output folder")
    parent = out
    while not parent.exists():  # the nearest existing folder must let us create OUT in it
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{out}: {parent} is not a folder; -o takes an output folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{out}: {parent} is not writable; give a writable output folder")


def check_image(im: Path) -> None:
    """``ValueError`` (one line) unless ``im`` is a readable image of at most
    :data:`MAX_IMAGE_PIXELS`; the size comes from the header, so a decompression bomb is
    refused before any pixel is decoded."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            # Pillow only warns between its limit and twice it; the size check below refuses
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(im) as f:  # reads the header only
                w, h = f.size
                if w * h <= MAX_IMAGE_PIXELS:
                    f.verify()
            if w * h <= MAX_IMAGE_PIXELS:
                with Image.open(im) as f:  # verify() checks the chunks; load() decodes the pixels
                    f.load()
    except Image.DecompressionBombError as e:
        raise ValueError(f"{im}: image too large ({e}); give a sketch of at most 4096 x 4096 pixels") from e
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise ValueError(f"{im}: not a readable image ({e})") from e
    if w * h > MAX_IMAGE_PIXELS:
        raise ValueError(f"{im}: image too large ({w} x {h} pixels; at most {MAX_IMAGE_PIXELS:,}, "
                         "e.g. 4096 x 4096); give a smaller sketch")


def write_prediction(text: str, version: str, out: Optional[Path], decode: bool = False, repair: bool = True) -> dict:
    """Parse ``text`` (the model's output) in ``version``'s frame and write what the command writes.

    With ``decode`` and ``repair`` a skeleton the decoder refuses is repaired first
    (:func:`sketch2minsurf.decoder.repair.decode_repaired`); ``skeleton.json`` stays the model's
    skeleton and ``report.json`` lists the changes under ``repair``.

    Returns ``{"status", "reason", "skeleton", "files", "repair"}``; raises ``ValueError`` when
    the text does not parse (after writing ``description.txt`` so the output can be read).
    """
    from sketch2minsurf.description import parse
    from sketch2minsurf.io import atomic_write_text

    files = []
    fixes: Optional[list] = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        files.append(atomic_write_text(out / "description.txt", text + "\n"))
    pr = parse(text, version)
    if not pr.ok or pr.skeleton is None:
        where = f"; the raw output is in {out / 'description.txt'}" if out is not None else ""
        raise ValueError(f"the model's output did not parse ({pr.label}){where}")
    if out is not None:
        files.append(atomic_write_text(out / "skeleton.json", pr.skeleton.to_json() + "\n"))
    if decode:
        from sketch2minsurf.decoder import DecodeError, decode as decode_skeleton, write_outputs

        if pr.frame != "camera":
            raise ValueError(f"version {version} writes the relative frame; decode needs sizes and the camera frame (use v3 or v4)")
        try:
            if repair:
                from sketch2minsurf.decoder.repair import decode_repaired

                result, actions = decode_repaired(pr.skeleton)
                fixes = [a.to_dict() for a in actions]
            else:
                result = decode_skeleton(pr.skeleton)
            files += write_outputs(result, out)
        except DecodeError as e:
            raise ValueError(f"the predicted skeleton did not decode: {e}") from e
    return {"status": pr.status, "reason": pr.reason, "skeleton": pr.skeleton, "files": [str(f) for f in files],
            "repair": fixes}


def predict_command(
    images: List[Path] = typer.Argument(..., help="the sketch image(s) of one subject, in the version's order (v3: line, shaded)"),
    model: Path = typer.Option(..., "--model", help="base model folder (e.g. data/models/tiny)"),
    adapter: Optional[Path] = typer.Option(None, "--adapter", help="LoRA adapter folder, or a training folder with train.json"),
    version: str = typer.Option("v4", "--version", "-v", help="dataset version the model was trained on (its prompt and frame)"),
    prompt: Optional[str] = typer.Option(None, "--prompt", help="prompt name (default: the training's, else the version's)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="output folder (description.txt, skeleton.json, surface)"),
    decode: bool = typer.Option(False, "--decode/--no-decode", help="also decode the skeleton into a surface (needs -o)"),
    repair: bool = typer.Option(
        True, "--repair/--no-repair", help="with --decode: repair a skeleton the decoder refuses (report.json lists the changes)"
    ),
    temperature: float = typer.Option(0.0, "--temperature", help="0 is greedy decoding"),
    top_p: float = typer.Option(0.95, "--top-p", help="nucleus mass when sampling"),
    max_new_tokens: int = typer.Option(1024, "--max-new-tokens", help="generation budget"),
    seed: int = typer.Option(0, "--seed", help="torch seed of the sampling"),
    constrained: bool = typer.Option(True, "--constrained/--free",
                                     help="generate under the version's description grammar (every output parses)"),
    max_nodes: int = typer.Option(16, "--max-nodes", help="most nodes the grammar allows", min=2),
) -> None:
    """Sketch to description to skeleton JSON (and to a surface with --decode)."""
    from sketch2minsurf.description import get_version
    from sketch2minsurf.prompts import get_prompt

    try:
        spec = get_version(version)
        if decode and out is None:
            raise ValueError("--decode writes surface files: give an output folder with -o OUT_DIR")
        if out is not None:
            _check_out_dir(out)  # before the model loads and generates, which takes minutes
        for im in images:
            if not im.is_file():
                raise ValueError(f"{im}: no such image file")
        for im in images:
            check_image(im)
        if temperature < 0 or not 0 < top_p <= 1 or max_new_tokens < 1:
            raise ValueError("--temperature >= 0, --top-p in (0, 1] and --max-new-tokens >= 1 needed")
        adapter_dir, trained_prompt = resolve_adapter(adapter)
        prompt_text = get_prompt(prompt or trained_prompt or spec.prompt)

        from sketch2minsurf.models.load import load_model
        from sketch2minsurf.training.data import Record

        from sketch2minsurf.grammar import GrammarLimits

        from .generate import generate_texts, token_grammar

        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()  # stderr keeps to the one line of an error
        net, proc = load_model(model, adapter_dir)
        grammar = token_grammar(proc, version, GrammarLimits(max_nodes=max_nodes)) if constrained else None
        rec = Record("predict", prompt_text, "", tuple(p.resolve() for p in images), None)
        text = generate_texts(net, proc, [rec], batch_size=1, max_new_tokens=max_new_tokens, temperature=temperature,
                              top_p=top_p, seed=seed, progress=False, grammar=grammar)[0][0]
        try:
            res = write_prediction(text, version, out, decode, repair)
        except OSError as e:
            raise ValueError(f"{out}: cannot write the prediction ({e.strerror or e})") from e
    except ValueError as e:
        _fail(str(e))
    if out is None:
        typer.echo(res["skeleton"].to_json())
    else:
        fixed = f", {len(res['repair'])} repair(s)" if res.get("repair") is not None else ""
        typer.echo(f"{out}: {res['skeleton'].n_nodes} nodes, {res['skeleton'].n_edges} edges{fixed}; wrote "
                   + ", ".join(Path(f).name for f in res["files"]))


def learning_check_command(
    base_model: Path = typer.Option(..., help="model folder (e.g. data/models/tiny)"),
    dataset: Path = typer.Option(..., help="dataset folder (e.g. data/datasets/v4)"),
    renders: Path = typer.Option(..., help="renders folder holding the ground truth"),
    adapter: Optional[Path] = typer.Option(None, help="LoRA adapter folder (e.g. data/train/v4_2/stage2/adapter)"),
    version: str = typer.Option("v4", help="dataset version"),
    test_file: Optional[List[str]] = typer.Option(
        None, help="test file inside the dataset folder; repeat for several (default: every test_*.jsonl, test_overlay.jsonl "
                   "first: the pass rule is the first one's)"),
    limit: Optional[int] = typer.Option(None, help="first N records of each test file only"),
    max_new_tokens: int = typer.Option(1024, help="generation budget per sample"),
    out: Optional[Path] = typer.Option(None, help="also write the report here (JSON)"),
    predictions: Optional[Path] = typer.Option(None, help="write every generated description here (JSONL: test_file, id, text, status, score)"),
    constrained: bool = typer.Option(False, "--constrained/--free",
                                     help="generate under the description grammar (free by default: the parse rate then says what the model learnt)"),
) -> None:
    """Per test set: parse rate, score, node count and position error against the best blind answer, and true- vs shuffled-image loss."""
    from sketch2minsurf.io import atomic_write_text

    from .learning_check import learning_check

    try:
        report = learning_check(base_model, dataset, renders, adapter=adapter, version=version, test_files=test_file or None,
                                limit=limit, max_new_tokens=max_new_tokens, constrained=constrained, predictions=predictions)
    except ValueError as e:
        _fail(str(e))
    text = json.dumps(report, indent=2)
    if out:
        atomic_write_text(out, text + "\n")
    typer.echo(text)
    failed = failed_criteria(report)
    if failed:
        typer.echo(f"learning check failed: {'; '.join(failed)}", err=True)
        raise typer.Exit(1)


def failed_criteria(report: dict) -> list[str]:
    """The conditions of the report's ``passed`` that do not hold, each with the numbers it compared.

    A report without ``passed``, or with an empty one, counts as failed: nothing was checked.
    """
    passed = report.get("passed")
    if not isinstance(passed, dict) or not passed:
        return ["no pass rule in the report"]
    margins = report.get("margins") or {}

    def num(key: str) -> str:
        v = report.get(key)
        return f"{v:.3f}" if isinstance(v, (int, float)) else "?"

    rel = margins.get("loss_relative")
    rel = f"{rel:.0%}" if isinstance(rel, (int, float)) else "?"
    why = {
        "parse_rate>=0.9": f"parse rate {num('parse_rate')} < 0.9",
        "beats_blind": f"mean score {num('mean_score')} not above the blind answer's {num('blind_score_test')} "
                       f"+ {margins.get('score', '?')}",
        "true_below_shuffled": f"loss with the true images {num('loss_true_images')} not {rel} below the shuffled "
                               f"images' {num('loss_shuffled_images')}",
    }
    return [f"{name} ({why.get(name, 'false')})" for name, ok in passed.items() if not ok]


if __name__ == "__main__":  # python -m sketch2minsurf.evaluation.cli --help
    typer.run(predict_command)
