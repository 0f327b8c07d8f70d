"""Model configs used directly: defaults without the data-given sizes, filled at build time (issue 20)."""

from __future__ import annotations

import pytest
import torch

from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig
from chip.utils.config import ConfigError


def test_with_dims_fills_only_the_data_given_sizes():
    s = StudentConfig(encoder_hidden=(8,), decoder_hidden=(8,), vq=VQConfig(n_codes=16, dim=4))
    filled = s.with_dims(obs_dim=12, prop_dim=7)
    assert (filled.obs_dim, filled.prop_dim) == (12, 7) and (s.obs_dim, s.prop_dim) == (0, 0)
    assert filled.vq == s.vq and filled.encoder_hidden == (8,)
    student = VQStudent(filled)
    assert student.encoder[0].in_features == 12 and student.decoder[0].in_features == 7 + 4
    p = PriorConfig(d_model=16, n_layers=1, n_heads=2, d_ff=32, tokenizer_hidden=16).with_dims(7, n_codes=16)
    prior = InteractionPrior(p)
    assert (p.prop_dim, p.n_codes) == (7, 16) and prior.prop_in.in_features == 7
    assert prior.head[-1].out_features == 16
    assert StudentConfig.from_dict(filled.to_dict()) == filled  # the checkpoint round trip


def test_unfilled_sizes_are_refused_in_one_line():
    with pytest.raises(ValueError, match=r"StudentConfig.obs_dim: expected >= 1 .*got 0"):
        VQStudent(StudentConfig())
    with pytest.raises(ValueError, match=r"PriorConfig.prop_dim: expected >= 1 .*got 0"):
        InteractionPrior(PriorConfig())


# the student_config layout every Stage-II / Stage-III checkpoint carries (written before issue 20's leftovers and
# after): the quantiser's settings nested under "vq", VQConfig's names
OLD_STUDENT_CONFIG = {
    "obs_dim": 12,
    "prop_dim": 7,
    "action_dim": 29,
    "encoder_hidden": [8],
    "decoder_hidden": [8],
    "vq": {"n_codes": 16, "dim": 4, "decay": 0.9, "beta": 0.5, "eps": 1e-05, "dead_threshold": 2.0},
    "obs_normalization": True,
}
# a Stage-II run config's ``student`` / ``prior`` entries as saved before (StudentNetConfig / PriorNetConfig)
OLD_RUN_MODELS = {
    "student": {
        "encoder_hidden": [8],
        "decoder_hidden": [8],
        "n_codes": 16,
        "code_dim": 4,
        "decay": 0.9,
        "beta": 0.5,
        "dead_threshold": 2.0,
    },
    "prior": {
        "history": 3,
        "d_model": 16,
        "n_layers": 1,
        "n_heads": 2,
        "d_ff": 32,
        "p_mask": 0.3,
        "tokenizer_hidden": 16,
    },
}


def test_student_config_flat_fields_are_the_quantizer_settings_and_checkpoints_keep_their_layout():
    flat = StudentConfig(
        obs_dim=12,
        prop_dim=7,
        encoder_hidden=(8,),
        decoder_hidden=(8,),
        n_codes=16,
        code_dim=4,
        decay=0.9,
        beta=0.5,
        dead_threshold=2.0,
    )
    assert flat.vq == VQConfig(n_codes=16, dim=4, decay=0.9, beta=0.5, dead_threshold=2.0)
    nested = StudentConfig(12, 7, 29, (8,), (8,), VQConfig(n_codes=16, dim=4, decay=0.9, beta=0.5, dead_threshold=2.0))
    assert nested == flat == StudentConfig.from_dict(OLD_STUDENT_CONFIG)  # positional, vq=, a checkpoint's dict
    d = flat.to_dict()
    d["encoder_hidden"], d["decoder_hidden"] = list(d["encoder_hidden"]), list(d["decoder_hidden"])  # as saved
    assert d == OLD_STUDENT_CONFIG  # the checkpoint layout is unchanged
    torch.manual_seed(0)
    old = VQStudent(StudentConfig.from_dict(OLD_STUDENT_CONFIG)).eval()
    new = VQStudent(flat).eval()
    new.load_state_dict(old.state_dict(), strict=True)  # same parameter and buffer layout
    obs, prop = torch.randn(5, 12), torch.randn(5, 7)
    torch.testing.assert_close(new(obs, prop)[0], old(obs, prop)[0])
    with pytest.raises(TypeError, match="unknown fields"):
        StudentConfig(codes=8)


def test_stage2_run_config_is_the_model_configs_with_the_users_keys_and_fills_the_data_sizes():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from chip import CONFIGS_DIR
    from chip.context import ContextSchema
    from chip.stages.config import Stage2Config, register_configs, validate_stage2_config
    from chip.stages.stage2 import build_models

    register_configs()
    keys = [
        "stage=2",
        "num_envs=4",
        "student.encoder_hidden=[8]",
        "student.decoder_hidden=[8]",
        "student.n_codes=16",
        "student.code_dim=4",
        "student.decay=0.9",
        "student.beta=0.5",
        "student.dead_threshold=2.0",
        "prior.history=3",
        "prior.d_model=16",
        "prior.n_layers=1",
        "prior.n_heads=2",
        "prior.d_ff=32",
        "prior.tokenizer_hidden=16",
    ]
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        cfg = compose(config_name="train_stage2", overrides=keys)
        bad = {
            k: compose(config_name="train_stage2", overrides=[*keys, k])
            for k in ("student.obs_dim=5", "prior.prop_dim=7", "prior.n_codes=8")
        }
        same = compose(config_name="train_stage2", overrides=[*keys, "prior.n_codes=16"])
    validate_stage2_config(cfg)
    validate_stage2_config(same)  # the prior's codes named as the student's: fine
    for key, node in bad.items():
        with pytest.raises(ConfigError, match=rf"field '{key.split('=')[0]}'"):
            validate_stage2_config(node)
    student, prior = build_models(cfg, obs_dim=12, prop_dim=7, schema=ContextSchema(names=("human_goal",)))
    assert student.cfg == StudentConfig.from_dict(OLD_STUDENT_CONFIG)  # the typed sizes, the env's widths
    assert prior.cfg == PriorConfig(prop_dim=7, n_codes=16, **OLD_RUN_MODELS["prior"])
    # a run config saved before (StudentNetConfig / PriorNetConfig entries) still merges into the schema
    merged = OmegaConf.merge(OmegaConf.structured(Stage2Config), OLD_RUN_MODELS)
    assert OmegaConf.to_object(merged.student) == StudentConfig.from_dict(
        {**OLD_STUDENT_CONFIG, "obs_dim": 0, "prop_dim": 0}
    )


def test_stage3_critic_sizes_are_the_critics_own_config():
    """``critic.*`` of a Stage-III run is ``TaskCriticConfig`` itself (no mirror): the Hydra node builds the critic
    with the user's sizes."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from chip import CONFIGS_DIR
    from chip.algorithms.post_training import TaskCritic, TaskCriticConfig
    from chip.stages.stage3_config import register_stage3_configs

    register_stage3_configs()
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        cfg = compose(
            config_name="train_stage3",
            overrides=[
                "stage=3",
                "critic.d_model=16",
                "critic.n_layers=1",
                "critic.n_heads=2",
                "critic.d_ff=24",
                "critic.head=[12]",
            ],
        )
    typed = OmegaConf.to_object(cfg.critic)
    assert type(typed) is TaskCriticConfig and typed == TaskCriticConfig(16, 1, 2, 24, [12])
    critic = TaskCritic({"privileged": 5, "goal": 3}, typed)
    assert len(critic.transformer.layers) == 1 and critic.transformer.layers[0].linear1.out_features == 24
    assert [m.out_features for m in critic.head if isinstance(m, torch.nn.Linear)] == [12, 1]
    assert critic(  # the value of a batch of 4
        {"privileged": torch.randn(4, 5), "goal": torch.randn(4, 3)}
    ).shape == (4, 1)
    assert TaskCritic({"privileged": 5}).transformer.layers[0].linear1.out_features == 1024  # the paper's default
