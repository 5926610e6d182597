"""A model folder cannot make the loader import code of its choosing, and adapters load from
safetensors only (peft would otherwise fall back to a pickled adapter_model.bin)."""

from __future__ import annotations

import json
import shutil
import sys

import pytest

from sketch2minsurf.models.load import check_adapter, load_model, load_vlm, processor_class


@pytest.mark.parametrize("name", ["s2ms_probe_module.Processor", "os.system", "sketch2minsurf.models.load.Path",
                                  "transformers.AutoModel", "transformers_evil.LlavaProcessor"])
def test_processor_class_outside_the_allowed_ones_is_refused(tiny_model_dir, tmp_path, monkeypatch, name):
    # A module on the path whose import would leave a mark: the loader must not import it.
    (tmp_path / "s2ms_probe_module.py").write_text(
        f"open({str(tmp_path / 'imported')!r}, 'w').write('yes')\nclass Processor: pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    folder = tmp_path / "m"
    shutil.copytree(tiny_model_dir, folder)
    info = json.loads((folder / "s2ms_model.json").read_text())
    info["processor_class"] = name
    (folder / "s2ms_model.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="is not a processor class of sketch2minsurf or transformers") as e:
        load_vlm(folder, dtype="float32")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "imported").exists() and "s2ms_probe_module" not in sys.modules


def test_processor_classes_of_the_package_and_of_transformers_load():
    from transformers import LlavaProcessor

    from sketch2minsurf.models.processor import S2MSVLProcessor

    assert processor_class("sketch2minsurf.models.processor.S2MSVLProcessor") is S2MSVLProcessor
    # transformers' classes are looked up by name among its exports, whatever module the file names.
    assert processor_class("transformers.models.llava.processing_llava.LlavaProcessor") is LlavaProcessor


def test_adapter_without_safetensors_is_refused(tiny_model_dir, tmp_path):
    adapter = tmp_path / "adapter"
    adapter.mkdir()
    (adapter / "adapter_config.json").write_text(json.dumps({"peft_type": "LORA", "r": 4}))
    (adapter / "adapter_model.bin").write_bytes(b"pickled weights would run code")
    with pytest.raises(ValueError, match="no adapter_model.safetensors") as e:
        load_model(tiny_model_dir, adapter, dtype="float32", device="cpu")
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="no adapter_config.json"):
        check_adapter(tmp_path)


def test_init_adapter_of_a_second_stage_needs_safetensors(tiny_model_dir, tmp_path):
    from sketch2minsurf.training.params import TrainParams
    from sketch2minsurf.training.run import attach_lora

    adapter = tmp_path / "adapter"
    adapter.mkdir()
    (adapter / "adapter_config.json").write_text(json.dumps({"peft_type": "LORA", "r": 4}))
    (adapter / "adapter_model.bin").write_bytes(b"x")
    model, _ = load_vlm(tiny_model_dir, dtype="float32")
    with pytest.raises(ValueError, match="no adapter_model.safetensors"):
        attach_lora(model, TrainParams.from_dict({}), adapter)
