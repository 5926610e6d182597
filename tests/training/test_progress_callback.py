"""The training progress in a log file: plain lines with the step count and the last loss."""

from __future__ import annotations

import re


def test_training_steps_are_lines_with_the_loss(monkeypatch, capsys):
    from transformers import TrainerState

    from sketch2minsurf.training.callback import S2MSProgressCallback

    monkeypatch.setenv("S2MS_PROGRESS", "lines")
    cb = S2MSProgressCallback("train stage2")
    state = TrainerState(max_steps=20, global_step=0, is_world_process_zero=True)
    cb.on_train_begin(None, state, None)
    for step in range(1, 21):
        state.global_step = step
        cb.on_step_end(None, state, None)
        if step % 5 == 0:
            cb.on_log(None, state, None, logs={"loss": 3.0 / step, "learning_rate": 1e-4, "epoch": 0.5})
    cb.on_train_end(None, state, None)
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert lines[0] == "train stage2: start, 20 steps"
    assert [int(re.match(r"train stage2: (\d+)/20 steps", s).group(1)) for s in lines[1:-1]] == list(range(2, 20, 2))
    assert lines[6].endswith(", loss=0.3, learning_rate=0.0001")  # step 12: the loss logged at step 10
    assert lines[-1].startswith("train stage2: done, 20/20 steps in ") and lines[-1].endswith("loss=0.15, learning_rate=0.0001")


def test_a_resumed_run_counts_from_its_checkpoint(monkeypatch, capsys):
    from transformers import TrainerState

    from sketch2minsurf.training.callback import S2MSProgressCallback

    monkeypatch.setenv("S2MS_PROGRESS", "lines")
    cb = S2MSProgressCallback("train single")
    state = TrainerState(max_steps=10, global_step=6, is_world_process_zero=True)
    cb.on_train_begin(None, state, None)
    for step in range(7, 11):
        state.global_step = step
        cb.on_step_end(None, state, None)
    cb.on_train_end(None, state, None)
    lines = capsys.readouterr().err.splitlines()
    assert [s.split(" (")[0] for s in lines[1:-1]] == ["train single: 7/10 steps", "train single: 8/10 steps", "train single: 9/10 steps"]
    assert lines[-1].startswith("train single: done, 10/10 steps")
