"""The flows' view of the DVC pipeline: run order, upstream closure, roles, re-evaluation plan,
params overlay and reading ``dvc repro``'s outcome. Fast: no Prefect server."""

from __future__ import annotations

import pytest
import yaml

from flows.dag import (
    DagError,
    Stage,
    _stable_toposort,
    apply_params_overlay,
    evaluation_stages,
    is_lock_error,
    merge_params,
    read_stages,
    reevaluation_plan,
    repro_outcome,
    resolve_rows,
    with_upstream,
)

from .conftest import ROOT

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _st(name: str, *up: str) -> Stage:
    return Stage(name, (f"out/{name}",), (), tuple(up))


# A pipeline shaped like the finished one: data, base model, per-row training and evaluation, report.
FULL = [
    _st("subjects"), _st("renders", "subjects"), _st("dataset@v1", "renders"), _st("dataset@v4", "renders"),
    _st("base_model", "dataset@v1", "dataset@v4"),
    _st("train@v1.0", "base_model", "dataset@v1"), _st("train@v4.2", "base_model", "dataset@v4"),
    _st("evaluate@v1.0", "train@v1.0"), _st("evaluate@v4.2", "train@v4.2"),
    _st("decode_predictions@v4.2", "evaluate@v4.2"),
    _st("report", "evaluate@v1.0", "evaluate@v4.2", "decode_predictions@v4.2"),
]


def test_read_stages_follows_dvc_yaml_in_dependency_order():
    stages = read_stages(ROOT)
    names = [s.name for s in stages]
    assert names[:2] == ["subjects", "renders"] and {"dataset@v1", "dataset@v4"} <= set(names)
    for i, s in enumerate(stages):  # every stage after everything it depends on
        assert all(names.index(u) < i for u in s.upstream), s
    assert next(s for s in stages if s.name == "renders").outs == ("data/renders",)


def test_read_stages_outside_a_pipeline_says_what_to_do(tmp_path):
    with pytest.raises(DagError, match="repository root"):
        read_stages(tmp_path)


def test_toposort_is_stable_and_rejects_cycles():
    assert _stable_toposort(["b", "a", "c"], {"a": set(), "b": {"a"}, "c": set()}) == ["a", "b", "c"]
    with pytest.raises(DagError, match="cycle"):
        _stable_toposort(["a", "b"], {"a": {"b"}, "b": {"a"}})


def test_with_upstream_takes_groups_and_keeps_order():
    plan = [s.name for s in with_upstream(FULL, ["train@v1.0"])]
    assert plan == ["subjects", "renders", "dataset@v1", "dataset@v4", "base_model", "train@v1.0"]
    assert [s.name for s in with_upstream(FULL, ["dataset"])][-2:] == ["dataset@v1", "dataset@v4"]
    with pytest.raises(DagError, match="no stage 'nope'.*subjects"):
        with_upstream(FULL, ["nope"])


def test_reevaluation_forces_the_rows_evaluation_and_the_report_only():
    plan, force = reevaluation_plan(FULL, ["v4.2"])
    assert force == {"evaluate@v4.2", "decode_predictions@v4.2", "report"}
    # The report needs every row's evaluation, so v1.0's runs too, unforced (DVC skips it if fresh).
    assert [s.name for s in plan][-4:] == ["evaluate@v1.0", "evaluate@v4.2", "decode_predictions@v4.2", "report"]
    with pytest.raises(DagError, match=r"unknown row\(s\) v9; rows with evaluation stages: v1.0, v4.2"):
        reevaluation_plan(FULL, ["v9"])


def test_reevaluation_without_an_evaluation_stage_names_it():
    data_only = FULL[:5]
    with pytest.raises(DagError, match="no evaluation stage yet .looked for evaluate, decode_predictions.") as e:
        evaluation_stages(data_only)
    assert "\n" not in str(e.value)
    with pytest.raises(DagError, match="no evaluation stage"):
        reevaluation_plan(data_only, ["v4.2"])


def test_merge_params_merges_mappings_and_replaces_the_rest():
    base = {"a": {"x": 1, "y": [1, 2], "z": {"k": 1}}, "b": 2}
    assert merge_params(base, {"a": {"y": [3], "z": {"j": 2}}, "c": 3}) == {
        "a": {"x": 1, "y": [3], "z": {"k": 1, "j": 2}}, "b": 2, "c": 3}
    assert base["a"]["z"] == {"k": 1}  # the input is not changed


def test_params_overlay_rewrites_params_yaml_whole(tmp_path):
    (tmp_path / "params.yaml").write_text("subjects: {n_train: 3000, seed: 1}\n")
    (tmp_path / "tiny.yaml").write_text("subjects: {n_train: 4}\n")
    apply_params_overlay(tmp_path, "tiny.yaml")
    assert yaml.safe_load((tmp_path / "params.yaml").read_text()) == {"subjects": {"n_train": 4, "seed": 1}}
    assert not list(tmp_path.glob(".params.*"))  # no temporary file left behind
    with pytest.raises(DagError, match="params overlay .*gpu.yaml not found"):
        apply_params_overlay(tmp_path, "gpu.yaml")


def test_params_overlay_can_replace_whole_sections(tmp_path):
    (tmp_path / "params.yaml").write_text("rows: {a: {name: A}, b: {name: B}}\nevaluate: {max_images: 10, samples: 1}\n")
    (tmp_path / "small.yaml").write_text("replace_sections: [rows]\nrows: {b: {name: B}}\nevaluate: {max_images: 2}\n")
    merged = apply_params_overlay(tmp_path, "small.yaml")
    assert merged == {"rows": {"b": {"name": "B"}}, "evaluate": {"max_images": 2, "samples": 1}}
    assert list(merged) == ["rows", "evaluate"]  # the sections keep their places
    (tmp_path / "bad.yaml").write_text("replace_sections: [baselines]\n")
    with pytest.raises(DagError, match="replace_sections must list sections that the overlay itself gives"):
        apply_params_overlay(tmp_path, "bad.yaml")


def _comments(text: str, dropped_sections: tuple[str, ...] = ()) -> list[str]:
    """The comment lines of a params file, less the indented ones inside ``dropped_sections``."""
    out, section = [], None
    for line in text.splitlines():
        if line[:1].isalpha():
            section = line.split(":", 1)[0]
        body = line.split(" #", 1)[1] if " #" in line and not line.lstrip().startswith("#") else None
        if line.lstrip().startswith("#") and not (line.startswith(" ") and section in dropped_sections):
            out.append(line.strip())
        elif body is not None and section not in dropped_sections:
            out.append("#" + body.rstrip())
    return out


@pytest.mark.parametrize("profile", ["params.gpu.yaml", "params.arch.yaml", "tests/orchestration/params.tiny.yaml"])
def test_a_profile_keeps_the_comments_and_anchors_of_params_yaml(tmp_path, profile):
    import shutil

    original = (ROOT / "params.yaml").read_text()
    (tmp_path / "params.yaml").write_text(original)
    shutil.copy(ROOT / profile, tmp_path / "profile.yaml")
    over = yaml.safe_load((ROOT / profile).read_text())
    replaced = tuple(over.get("replace_sections") or ())
    merged = apply_params_overlay(tmp_path, "profile.yaml")
    text = (tmp_path / "params.yaml").read_text()
    assert yaml.safe_load(text) == merged
    assert text.splitlines()[0] == "# params.yaml with profile.yaml merged in by the Prefect flow (flows/dag.py)"
    # Every comment stays (those inside a section the profile replaces go with it), in order.
    assert _comments(text)[1:] == _comments(original, replaced)
    # Applying it again changes nothing: the header is not repeated.
    apply_params_overlay(tmp_path, "profile.yaml")
    assert (tmp_path / "params.yaml").read_text() == text


def test_a_profile_that_changes_an_aliased_value_changes_that_alias_only(tmp_path):
    (tmp_path / "params.yaml").write_text(
        "# the models\nbase_models:\n  a: {pretrain: &short {steps: 1, lr: 2}}  # shared\n"
        "  b: {pretrain: *short}\n  c: {pretrain: *short}\n")
    (tmp_path / "over.yaml").write_text("base_models: {c: {pretrain: {steps: 5}}}\n")
    merged = apply_params_overlay(tmp_path, "over.yaml")
    got = yaml.safe_load((tmp_path / "params.yaml").read_text())
    assert got == merged
    assert [got["base_models"][k]["pretrain"] for k in "abc"] == [{"steps": 1, "lr": 2}] * 2 + [{"steps": 5, "lr": 2}]
    text = (tmp_path / "params.yaml").read_text()
    assert "&short" in text and "*short" in text and "# the models" in text and "# shared" in text


def test_a_profile_that_drops_rows_regenerates_the_report_deps(repo_copy):
    from tasks._deps import stale

    apply_params_overlay(repo_copy, "tests/orchestration/params.tiny.yaml")
    assert stale(repo_copy) == []
    report = next(s for s in read_stages(repo_copy) if s.name == "report")
    tiny = yaml.safe_load((ROOT / "tests/orchestration/params.tiny.yaml").read_text())
    assert set(report.upstream) == {f"{g}@{k}" for k in tiny["rows"] for g in ("evaluate", "decode_predictions")} | {
        f"baseline@{k}" for k in tiny["baselines"]}
    deps = yaml.safe_load((repo_copy / "dvc.yaml").read_text())["stages"]["report"]["deps"]
    assert "data/eval/v4_2/metrics.json" in deps and "data/eval/v1_0/metrics.json" not in deps


def test_rows_resolve_from_keys_or_table_names(tmp_path):
    (tmp_path / "params.yaml").write_text("rows: {v4_2: {name: v4.2}}\nbaselines: {prior: {name: prior}}\n")
    assert resolve_rows(tmp_path, ["v4.2", "v4_2", "prior", "v9"]) == ["v4_2", "v4_2", "prior", "v9"]


def test_repro_outcome_and_lock_errors():
    assert repro_outcome("renders", "Running stage 'renders':\n> python ...") == "ran"
    assert repro_outcome("renders", "Stage 'renders' didn't change, skipping") == "unchanged"
    assert repro_outcome("renders", "Stage 'renders' is cached - skipping run, checking out outputs") == "restored"
    assert is_lock_error("ERROR: Unable to acquire lock. Most likely another DVC process is running")
    assert not is_lock_error("ERROR: failed to reproduce 'renders'")


def test_stage_output_is_the_stages_own_lines():
    """What `dvc repro` printed, as DVC 3 prints it, less DVC's banner, echo, lock and hints."""
    from flows.dag import stage_output

    out = ("Running stage 'train@v4_2':\n> python -m tasks.train --row v4_2\nloading the base model\n"
           "> a line the stage itself prints\nwrote data/train/v4_2\nGenerating lock file 'dvc.lock'\n"
           "Updating lock file 'dvc.lock'\n\nTo track the changes with git, run:\n\n\tgit add dvc.lock\n\n"
           "To enable auto staging, run:\n\n\tdvc config core.autostage true\n"
           "Use `dvc push` to send your updates to remote storage.\n")
    assert stage_output("train@v4_2", out) == ("loading the base model\n> a line the stage itself prints\n"
                                               "wrote data/train/v4_2")
    assert stage_output("x", "Stage 'x' didn't change, skipping\nData and pipelines are up to date.\n") == ""


def test_read_stages_gives_each_stage_its_resolved_command():
    stages = {s.name: s for s in read_stages(ROOT)}
    assert stages["dataset@v4"].cmd.startswith("python -m tasks.dataset --version v4 ")
    assert "data/datasets/v4" in stages["dataset@v4"].cmd and "${" not in stages["dataset@v4"].cmd
