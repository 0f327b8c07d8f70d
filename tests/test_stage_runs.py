"""Runs that say what they do and keep what they learned (issue 19, sections 3-5): the setup line and
auto num_envs, per-iteration ETA lines, signals held across the update/counter advance, expert coverage,
non-finite stops, content hashes."""

from __future__ import annotations

import os
import signal
from types import SimpleNamespace

import pytest
from omegaconf import OmegaConf

from chip.stages.run_control import (
    GracefulInterrupt,
    IterationReport,
    announce_setup,
    check_finite,
    format_duration,
)


def test_announce_resolves_auto_num_envs_like_stage1():
    cfg = OmegaConf.create({"device": "auto", "num_envs": 0, "env": {"sim_backend": "auto"}})
    num_envs, line = announce_setup("stage3", cfg, "cpu")
    assert (
        num_envs == 64
        and cfg.num_envs == 0
        and "num_envs=64 (auto for the CPU" in line
        and "device=cpu (auto: no CUDA" in line
    )
    assert "sim backend=mujoco" in line and "GPU" not in line
    cfg = OmegaConf.create({"device": "cpu", "num_envs": 7, "env": {"sim_backend": "auto"}})
    num_envs, line = announce_setup("stage2", cfg, "cpu")
    assert num_envs == 7 and "num_envs=7 (requested)" in line


def test_iteration_line_counts_and_eta(monkeypatch):
    import chip.stages.run_control as rc

    now = [100.0]
    monkeypatch.setattr(rc.time, "time", lambda: now[0])
    report = IterationReport("stage2", start=10, count=5)
    now[0] = 104.0  # two iterations (10, 11) in 4 s: 2 s/it, 3 left → 6 s
    line = report.line(11, {"bc": 0.5, "other": 1.0}, ("bc", "missing"))
    assert line == "[stage2] it 2/5 (iteration 11) · 2.00 s/it · ETA 0:00:06 · bc=0.5"
    assert format_duration(3723) == "1:02:03"


def test_a_signal_inside_the_critical_block_waits_for_the_counter():
    """The race of issue 19: a SIGTERM between the end of an update and the counter's advance must not leave the
    counter one behind (the finished iteration then goes unsaved)."""
    done = -1
    with GracefulInterrupt() as stop:
        with pytest.raises(KeyboardInterrupt) as info:
            for it in range(3):
                with stop.critical():
                    os.kill(os.getpid(), signal.SIGTERM)  # arrives "at the end of the update"
                    done = it  # the counter still advances
        assert info.value.signum == signal.SIGTERM
        assert done == 0  # raised right after the block: iteration 0 counted, iteration 1 never started
        with pytest.raises(KeyboardInterrupt) as info:  # outside a critical block: at once
            os.kill(os.getpid(), signal.SIGINT)
        assert info.value.signum == signal.SIGINT
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored


def test_non_finite_values_stop_naming_the_iteration():
    check_finite({"bc": 1.0}, 3, "stage2", None)
    with pytest.raises(RuntimeError, match=r"iteration 3: .*'loss_prior': nan"):
        check_finite({"bc": 1.0, "loss_prior": float("nan")}, 3, "stage2", "model_1.pt")


def test_missing_experts_are_refused_unless_allowed(tmp_path, capsys):
    from chip.motion.synthetic import write_synthetic_corpus
    from chip.stages.stage2 import check_expert_coverage
    from chip.utils.config import ConfigError

    corpus = write_synthetic_corpus(tmp_path / "c", ("locomotion", "trashcan", "woodchair"), 1, 0.5)
    with pytest.raises(
        ConfigError,
        match=r"categories \['trashcan', 'woodchair'\] whose experts \['trashcan', "
        r"'woodchair'\].*allow_missing_experts=true",
    ):
        check_expert_coverage(str(corpus), str(tmp_path), ("locomotion",), listed=False, allow_missing=False)
    check_expert_coverage(str(corpus), str(tmp_path), ("locomotion",), listed=False, allow_missing=True)
    assert "not distilled (no teacher): categories ['trashcan', 'woodchair']" in capsys.readouterr().out
    check_expert_coverage(str(corpus), str(tmp_path), ("locomotion",), listed=True, allow_missing=False)
    check_expert_coverage(str(corpus), str(tmp_path), ("locomotion", "trashcan", "woodchair"), False, False)


def test_finite_teacher_weights_are_checked(tmp_path):
    import torch

    from chip.policies.mixture import check_finite_weights
    from chip.utils.checkpoint import CheckpointError

    actor = SimpleNamespace(state_dict=lambda: {"a.weight": torch.ones(2), "b.bias": torch.tensor([1.0, float("inf")])})
    with pytest.raises(CheckpointError, match=r"x/policy\.pt.*'b\.bias'"):
        check_finite_weights(actor, "x/policy.pt", "trashcan")


def test_stage3_eval_protocol_quick_on_cpu_full_by_flag():
    from chip.eval.tasks import eval_protocol

    assert eval_protocol(0, 40, "cpu", False)[0] == 40 and "quick" in eval_protocol(0, 40, "cpu", False)[1]
    assert eval_protocol(0, 10, "cpu", True) == (1000, "full: 100 episodes per room (the paper's protocol)")
    assert eval_protocol(0, 10, "cuda:0", False)[0] == 1000
    assert eval_protocol(7, 10, "cpu", True)[0] == 7
