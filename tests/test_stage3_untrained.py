"""Issue 30 §1: what the Stage-II prior never trained on cannot enter Stage III silently (CPU, tiny sizes).

One tiny Stage II (teachers locomotion + trashcan, no scene expert, a corpus that also holds scene clips) records
per modality / object category the samples whose δ the prior was fed; Stage III on that checkpoint masks height
(δ = 0 for π_φ, its CFG reference and the KL), refuses a task requiring it, refuses objects no sample showed
unless ``allow_unseen_objects=true``, and refuses checkpoints written before the record.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from test_stage2_cli import TINY as TINY2
from test_stage3_cli import TINY as TINY3

from chip import CONFIGS_DIR
from chip.algorithms.distillation import Distillation
from chip.motion.categories import CATEGORIES, CATEGORY_OBJECT
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import make_runner
from chip.stages.stage3_config import register_stage3_configs
from chip.utils.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from chip.utils.config import ConfigError

register_configs(), register_stage3_configs()
TEACHERS = ("locomotion", "trashcan")
UNSEEN = ["largetable", "plasticbox", "woodchair"]  # env.objects (RELOCATION_OBJECTS order) without a teacher


def compose_run(name: str, overrides: list[str], mode: str = "train"):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return run(compose(config_name=name, overrides=overrides), mode)


@pytest.fixture(scope="module")
def distilled(tmp_path_factory) -> dict:
    """A 2-iteration Stage II; {"ckpt": path, "out": its stdout, "fed": δ sums (M,) and per-category object samples
    (C,) counted here from each update's buffer, "samples": buffer samples}."""
    root = tmp_path_factory.mktemp("s2")
    corpus = write_synthetic_corpus(root / "corpus", ("locomotion", "box_transport", "trashcan", "scene"), 2, 1.0)
    for i, name in enumerate(TEACHERS):  # random tiny Stage-I actors, written by Stage I's own runner
        with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
            cfg = compose(
                config_name="train",
                overrides=[
                    "stage=1",
                    f"expert={name}",
                    f"corpus={corpus}",
                    "num_envs=2",
                    "device=cpu",
                    f"seed={i}",
                    "ppo.hidden_dims=[16]",
                    "ppo.minibatch_size=2",
                ],
            )
        runner = make_runner(cfg, "cpu", None, None)
        runner.write_checkpoint(root / "experts" / name / "policy.pt", 0, runner.checkpoint_state())
    fed = {"avail": 0, "objects": torch.zeros(len(CATEGORIES), dtype=torch.long), "samples": 0}
    update = Distillation.update

    def counting(self, buffer, generator=None):  # the hand count: every filled (T, N) sample of the buffer once
        avail, cat = buffer.avail[: buffer.step].flatten(0, 1), buffer.category[: buffer.step].flatten(0, 1)
        names = self.prior.schema.names
        obj = avail[:, names.index("bps")] | avail[:, names.index("prox")]
        fed["avail"] = fed["avail"] + avail.long().sum(0)
        fed["objects"] += torch.bincount(cat[obj], minlength=len(CATEGORIES))
        fed["samples"] += avail.shape[0]
        return update(self, buffer, generator)

    out = root / "stdout.txt"
    with pytest.MonkeyPatch.context() as mp:
        import contextlib
        import io

        mp.setattr(Distillation, "update", counting)
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            compose_run(
                "train_stage2",
                [
                    "stage=2",
                    f"experts={root / 'experts'}",
                    f"corpus={corpus}",
                    f"run_dir={root / 'run'}",
                    "teachers=[locomotion,trashcan]",
                    *TINY2,
                    "num_envs=8",
                ],
            )
        out.write_text(buf.getvalue())
    return {"ckpt": root / "run" / "model_1.pt", "out": out.read_text(), "fed": fed}


def test_stage2_records_what_the_prior_was_fed_and_names_the_untrained(distilled):
    """height: 0 (no scene teacher; the δ of every buffer has it unset); every other count = the hand count of
    δ_m over the buffers, > 0; each sample has exactly one goal; bps = prox = the object goal; per object category
    the samples with bps/prox (box via the locomotion expert, trashcan) and 0 for the three without a teacher."""
    ckpt = load_checkpoint(distilled["ckpt"], "chip.stage2")
    names, fed, n = ckpt["context_schema"]["names"], distilled["fed"], distilled["fed"]["samples"]
    counts = ckpt["trained_modalities"]
    assert n == 2 * 4 * 8 and list(counts) == names  # 2 iterations x 4 steps x 8 envs
    assert counts == dict(zip(names, fed["avail"].tolist(), strict=True))
    assert counts["height"] == 0 and all(counts[m] > 0 for m in names if m != "height"), counts
    assert counts["human_goal"] + counts["object_goal"] == n  # one goal per sample
    assert counts["bps"] == counts["prox"] == counts["object_goal"]
    objects = ckpt["trained_objects"]
    assert objects == {c: int(fed["objects"][CATEGORIES.index(c)]) for c in CATEGORY_OBJECT}
    assert objects["box_transport"] > 0 and objects["trashcan"] > 0 and sum(objects.values()) == counts["bps"]
    assert all(objects[c] == 0 for c in UNSEEN) and ckpt["text_trained"] is False
    lines = distilled["out"].splitlines()
    line = next(i for i, s in enumerate(lines) if "not distilled: modalities" in s)
    assert lines[line] == (
        "[stage2] experts ['hsi', 'plasticbox', 'largetable', 'woodchair'] not distilled: "
        "modalities ['height'] and object categories ['plasticbox', 'largetable', 'woodchair'] get "
        "no Stage-II sample and stay untrained (Stage III masks them, or refuses a task that needs "
        "them)"
    )
    assert line < next(i for i, s in enumerate(lines) if "collecting the first rollout" in s)  # before training


def test_distillation_counts_each_sample_once_not_per_epoch():
    """Hand count on a known buffer: δ_height set on 5 of 12 samples, δ_bps on 3 of them (category 3 = trashcan)."""
    from chip.algorithms.distillation import DistillationBuffer, DistillationConfig
    from chip.context import ContextSchema
    from chip.models.prior import InteractionPrior, PriorConfig
    from chip.models.student import StudentConfig, VQStudent
    from chip.models.vq import VQConfig

    schema = ContextSchema(names=("height", "bps", "human_goal"))
    torch.manual_seed(0)
    student = VQStudent(StudentConfig(6, 4, 29, (8,), (8,), VQConfig(n_codes=4, dim=4)))
    prior = InteractionPrior(
        PriorConfig(4, 2, n_codes=4, d_model=8, n_layers=1, n_heads=2, d_ff=16, tokenizer_hidden=8), schema
    )
    alg = Distillation(student, prior, DistillationConfig(minibatch_size=5, num_learning_epochs=3))
    buf = DistillationBuffer(3, 4, 6, 2, 4, {m: schema.shape(m) for m in schema.names}, 3, 29, "cpu")
    avail = torch.zeros(3, 4, 3, dtype=torch.bool)
    avail.view(12, 3)[:5, 0] = True
    avail.view(12, 3)[2:5, 1] = True
    category = torch.full((3, 4), CATEGORIES.index("trashcan"))
    for t in range(3):
        ctx = {m: torch.randn(4, *schema.shape(m)) for m in schema.names}
        buf.add(torch.randn(4, 6), torch.randn(4, 2, 4), ctx, avail[t], torch.randn(4, 29), category[t])
    alg.update(buf)
    assert alg.trained_modalities.tolist() == [5, 3, 0]
    assert alg.trained_categories[CATEGORIES.index("trashcan")] == 3 and int(alg.trained_categories.sum()) == 3


def test_stage3_masks_height_for_the_policy_the_cfg_reference_and_the_kl(distilled, tmp_path, capsys, monkeypatch):
    """Navigation gives δ_height = 1 everywhere; on a prior that never trained height, every δ that π_φ (rollout
    and update), the CFG reference (``guided_logits``) and the KL read has height 0, said in one line; the run config
    and checkpoint record it and the Stage-III checkpoint's policy loads masked."""
    import chip.algorithms.post_training as pt
    from chip.policies.skill_token import SkillTokenPolicy

    seen = {"act": [], "reference": [], "update": [], "obs_height": []}
    act_tokens, loss, guided_logits = pt.PostTraining.act_tokens, pt.PostTraining.loss, pt.guided_logits
    inputs = SkillTokenPolicy.inputs

    def rec(key, fn):
        def wrapped(*a, **k):
            seen[key].append(a[3])  # δ: (self | prior, hist, ctx, avail, ...)
            return fn(*a, **k)

        return wrapped

    def raw_inputs(self, obs):
        from chip.policies.skill_token import token_head_inputs

        seen["obs_height"].append(token_head_inputs(obs, self.schema, self.history)[2][:, 0])
        return inputs(self, obs)

    monkeypatch.setattr(pt.PostTraining, "act_tokens", rec("act", act_tokens))
    monkeypatch.setattr(pt.PostTraining, "loss", rec("update", loss))
    monkeypatch.setattr(pt, "guided_logits", rec("reference", guided_logits))
    monkeypatch.setattr(SkillTokenPolicy, "inputs", raw_inputs)
    run_dir = tmp_path / "run"
    compose_run(
        "train_stage3",
        [
            "stage=3",
            "task=navigation",
            f"prior_checkpoint={distilled['ckpt']}",
            f"run_dir={run_dir}",
            *TINY3,
            "max_iterations=1",
        ],
    )
    out = capsys.readouterr().out
    assert (
        f"[stage3] modalities ['height'] have no Stage-II sample in {distilled['ckpt']}: masked (δ = 0) for the "
        "policy, the CFG reference and the KL"
    ) in out.splitlines()
    assert all(bool(h.all()) for h in seen["obs_height"])  # the env marks height available: masking is needed
    h = load_checkpoint(distilled["ckpt"], "chip.stage2")["context_schema"]["names"].index("height")
    for key in ("act", "reference", "update"):
        assert seen[key], key
        assert not any(bool(a[:, h].any()) for a in seen[key]), f"{key}: δ_height set"
        assert any(bool(a.any()) for a in seen[key]), f"{key}: everything masked"  # the goal stays available
    ckpt = load_checkpoint(run_dir / "model_0.pt", "chip.stage3")
    assert ckpt["config"]["stage2_coverage"] == {"masked_modalities": ["height"], "unseen_objects": []}
    assert ckpt["trained_modalities"]["height"] == 0 and ckpt["unseen_objects"] == []
    assert SkillTokenPolicy.from_checkpoint(run_dir / "model_0.pt").masked == ("height",)  # eval / export: masked
    report = compose_run(
        "eval_stage3",
        [
            "stage=3",
            "task=navigation",
            f"checkpoint={run_dir / 'model_0.pt'}",
            "device=cpu",
            "num_envs=2",
            "num_episodes=2",
            "scenes=[room_001]",
            f"output={tmp_path / 'eval.json'}",
        ],
        "eval",
    )
    assert report["masked_modalities"] == ["height"] and report["unseen_objects"] == []
    assert "[stage3] modalities ['height'] have no Stage-II sample" in capsys.readouterr().out


def test_stage3_refuses_a_task_that_requires_an_untrained_modality(distilled, tmp_path):
    with pytest.raises(
        ConfigError,
        match=r"task_cfg.required_modalities: the Stage-II prior of .* never trained "
        r"\['height'\] \(trained_modalities \{'height': 0",
    ):
        compose_run(
            "train_stage3",
            [
                "stage=3",
                "task=navigation",
                f"prior_checkpoint={distilled['ckpt']}",
                f"run_dir={tmp_path / 'run'}",
                *TINY3,
                "task_cfg.required_modalities=[height]",
            ],
        )
    assert not list((tmp_path / "run").iterdir())  # refused before anything was written
    compose_run(
        "train_stage3",
        [
            "stage=3",
            "task=navigation",
            f"prior_checkpoint={distilled['ckpt']}",
            f"run_dir={tmp_path / 'ok'}",
            *TINY3,
            "max_iterations=1",
            "task_cfg.required_modalities=[human_goal]",
        ],
    )  # a trained one: runs
    with pytest.raises(ValueError, match="required_modalities: \\['heigth'\\] are not modalities"):
        from chip.envs.tasks.registry import task_config

        task_config("navigation", {"required_modalities": ["heigth"]})


def test_stage3_refuses_unseen_objects_unless_allowed(distilled, tmp_path, capsys):
    """Relocation samples five objects; the prior saw two (box, trashcan): refused naming the other three; with
    ``allow_unseen_objects=true`` it warns and records them in the run config and checkpoint."""
    from chip.stages.stage3 import check_objects

    base = ["stage=3", "task=relocation", f"prior_checkpoint={distilled['ckpt']}", *TINY3, "max_iterations=1"]
    with pytest.raises(
        ConfigError,
        match=r"env.objects: the Stage-II prior of .* never saw objects "
        r"\['largetable', 'plasticbox', 'woodchair'\].*allow_unseen_objects=true",
    ):
        compose_run("train_stage3", [*base, f"run_dir={tmp_path / 'no'}"])
    assert not list((tmp_path / "no").iterdir())
    ckpt2 = load_checkpoint(distilled["ckpt"], "chip.stage2")
    assert check_objects("relocation", ["box", "trashcan"], ckpt2, False, "x") == []  # the seen ones pass
    assert check_objects("navigation", UNSEEN, ckpt2, False, "x") == []  # no objects in navigation
    capsys.readouterr()
    compose_run("train_stage3", [*base, f"run_dir={tmp_path / 'yes'}", "allow_unseen_objects=true"])
    assert (
        f"[stage3] warning: allow_unseen_objects=true: task relocation samples objects {UNSEEN} that the "
        "Stage-II prior never saw (recorded as unseen_objects in the run config and checkpoint)"
    ) in capsys.readouterr().out.splitlines()
    ckpt = load_checkpoint(tmp_path / "yes" / "model_0.pt", "chip.stage3")
    assert ckpt["unseen_objects"] == UNSEEN and ckpt["config"]["allow_unseen_objects"] is True
    assert ckpt["config"]["stage2_coverage"]["unseen_objects"] == UNSEEN


def resave(ckpt: dict, path: Path, drop: tuple[str, ...] = ()) -> Path:
    """``ckpt`` (a loaded Stage-II checkpoint) written again to ``path`` without the fields ``drop``."""
    written = ("kind", "schema_version", "iteration", "config", "config_yaml", "content_sha256")  # save_checkpoint's
    state = {k: v for k, v in ckpt.items() if k not in drop + written}
    return save_checkpoint(path, state, ckpt["config"], "chip.stage2", int(ckpt["iteration"]))


def test_stage3_text_follows_its_count(tmp_path, capsys):
    """A prior whose schema has text but whose count is 0: text is masked (one line) and ``env.text=true`` is
    refused (its explicit requirement), even though the schema holds the modality."""
    from test_stage3_cli import tiny_stage2_checkpoint

    ckpt = load_checkpoint(tiny_stage2_checkpoint(tmp_path / "s2"), "chip.stage2")
    ckpt["trained_modalities"]["text"] = 0
    path = resave(ckpt, tmp_path / "no_text" / "model_0.pt")
    with pytest.raises(ConfigError, match="env.text=true but the Stage-II prior never saw text"):
        compose_run(
            "train_stage3",
            [
                "stage=3",
                "task=relocation",
                f"prior_checkpoint={path}",
                f"run_dir={tmp_path / 'run'}",
                *TINY3,
                "env.text=true",
            ],
        )
    assert "[stage3] modalities ['text'] have no Stage-II sample" in capsys.readouterr().out


def test_checkpoints_written_before_the_record_are_refused(distilled, tmp_path):
    """A Stage-II checkpoint without ``trained_modalities``: one line from Stage III train / eval and a Stage-II
    resume, never a silent "everything trained"."""
    ckpt = load_checkpoint(distilled["ckpt"], "chip.stage2")
    old = resave(ckpt, tmp_path / "old" / "model_1.pt", ("trained_modalities", "trained_objects"))
    match = r"old/model_1\.pt: the Stage-II checkpoint predates the field 'trained_modalities'"
    with pytest.raises(CheckpointError, match=match):
        compose_run(
            "train_stage3",
            ["stage=3", "task=navigation", f"prior_checkpoint={old}", f"run_dir={tmp_path / 'run'}", *TINY3],
        )
    with pytest.raises(CheckpointError, match=match):
        compose_run(
            "eval_stage3",
            [
                "stage=3",
                "task=navigation",
                f"prior_checkpoint={old}",
                "device=cpu",
                "num_envs=2",
                "num_episodes=2",
                "scenes=[room_001]",
            ],
            "eval",
        )
    with pytest.raises(CheckpointError, match=match):
        compose_run("train_stage2", ["stage=2", f"resume={old}", *TINY2])
    assert Path(old).parent.is_dir() and sorted(p.name for p in Path(old).parent.iterdir()) == ["model_1.pt"]
