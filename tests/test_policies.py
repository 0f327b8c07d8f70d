"""``chip.policies``: a Stage-I actor rebuilt from its checkpoint alone, per-env expert routing, the tanh head."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from chip import CONFIGS_DIR
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.models.actor_critic import TanhMLPModel
from chip.motion.categories import category_index
from chip.motion.synthetic import write_synthetic_corpus
from chip.policies import ExpertMixture, Policy
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import CHECKPOINT_KIND, load_library, make_runner
from chip.utils.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

register_configs()


def train_overrides(root: Path, corpus: Path) -> list[str]:
    return [
        "stage=1",
        "expert=trashcan",
        "num_envs=4",
        "max_iterations=2",
        "device=cpu",
        f"corpus={corpus}",
        f"run_dir={root / 'run'}",
        "ppo.num_steps_per_env=4",
        "ppo.hidden_dims=[32,16]",
    ]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """(run dir, corpus) of a 2-iteration CPU training of the trashcan expert."""
    root = tmp_path_factory.mktemp("policies")
    corpus = write_synthetic_corpus(root / "corpus", ("trashcan",), 2, 1.0)
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        run(compose(config_name="train", overrides=train_overrides(root, corpus)), "train")
    return root / "run", corpus


def training_actor(run_dir: Path, corpus: Path):
    """The actor as Stage-I training holds it: the rsl-rl runner of ``make_runner`` restored from ``model_1.pt``
    (what ``resume=`` does), in inference mode; an independent reference for ``Policy.from_checkpoint``."""
    model = run_dir / "model_1.pt"
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[*train_overrides(run_dir.parent, corpus), f"resume={model}"])
    return make_runner(cfg, "cpu", load_checkpoint(model, CHECKPOINT_KIND), None).get_inference_policy()


def _env_obs(corpus: Path) -> tuple[TensorDict, TrackingEnv]:
    env = TrackingEnv(TrackingEnvConfig(), load_library(str(corpus), "trashcan", "cpu"), num_envs=4, device="cpu")
    return env.get_observations(), env


def test_from_checkpoint_acts_as_the_trained_actor(trained):
    run_dir, corpus = trained
    obs, env = _env_obs(corpus)
    noisy = obs.clone()
    for g in noisy.keys():
        noisy[g] = noisy[g] + torch.randn_like(noisy[g])  # off-reference states too
    reference = training_actor(run_dir, corpus)
    assert int(reference.obs_normalizer.count) > 0  # trained normaliser statistics are part of the check
    for file in ("policy.pt", "model_1.pt"):
        policy = Policy.from_checkpoint(run_dir / file, "cpu")
        assert policy.obs_groups == ("proprio", "reference", "object") and policy.name == "trashcan"
        for o in (obs, noisy):
            with torch.inference_mode():
                expected = reference(o)  # (4, 29)
            assert torch.equal(policy.act(o), expected)
        policy.reset(torch.ones(4, dtype=torch.bool))
    assert not torch.equal(policy.act(noisy, deterministic=False), policy.act(noisy))


def test_a_wrong_or_missing_obs_schema_is_refused(trained, tmp_path):
    run_dir, _ = trained
    ckpt = load_checkpoint(run_dir / "policy.pt", CHECKPOINT_KIND)
    schema = ckpt["obs_schema"]  # {group: {"terms": [...], "size": int}}: the one record of the layout
    assert set(schema) >= {"proprio", "reference", "object"} and all(s["terms"] for s in schema.values())
    assert not any("obs_dims" in load_checkpoint(run_dir / f, CHECKPOINT_KIND) for f in ("policy.pt", "model_1.pt"))
    state = {"actor_state_dict": ckpt["actor_state_dict"], "obs_schema": schema}
    state["obs_schema"]["object"]["size"] += 1
    bad = save_checkpoint(tmp_path / "bad.pt", state, ckpt["config"], CHECKPOINT_KIND, 1)
    with pytest.raises(CheckpointError, match="bad.pt: 'actor_state_dict' does not fit"):
        Policy.from_checkpoint(bad)
    del state["obs_schema"]
    with pytest.raises(CheckpointError, match=r"none\.pt: field 'obs_schema' missing; expected \{group") as e:
        Policy.from_checkpoint(save_checkpoint(tmp_path / "none.pt", state, ckpt["config"], CHECKPOINT_KIND, 1))
    assert "\n" not in str(e.value)


class _Constant(torch.nn.Module):
    """Action k·1000 + env id (read from proprio[:, 0]) in every dimension; counts its calls."""

    def __init__(self, k: int) -> None:
        super().__init__()
        self.k, self.calls = k, 0

    def forward(self, obs, stochastic_output: bool = False):
        self.calls += 1
        return (1000.0 * self.k + obs["proprio"][:, :1]).expand(-1, 29)

    def reset(self, dones=None) -> None:
        pass


def test_mixture_routes_each_env_to_its_expert():
    names = ("locomotion", "hsi", "trashcan")
    mix = ExpertMixture({n: Policy(_Constant(k), ("proprio",), {"proprio": 3}, n) for k, n in enumerate(names)})
    cats = ["box_transport", "trashcan", "scene", "locomotion", "trashcan", "box_transport"]
    index = mix.expert_index(torch.tensor([category_index(c) for c in cats]))  # (6,)
    assert index.tolist() == [0, 2, 1, 0, 2, 0]
    n = len(cats)
    obs = TensorDict({"proprio": torch.arange(n, dtype=torch.float32)[:, None].expand(n, 3)}, batch_size=[n])
    actions = mix.act(obs, index)  # (6, 29)
    assert actions.shape == (n, 29)
    assert torch.equal(actions, (1000.0 * index + torch.arange(n))[:, None].expand(n, 29).float())
    assert [p.actor.calls for p in mix.experts] == [1, 1, 1]  # one batched call per expert
    mix.act(obs[:2], index[:1].expand(2))
    assert [p.actor.calls for p in mix.experts] == [2, 1, 1]  # experts without envs are not called
    with pytest.raises(KeyError, match=r"categories \['woodchair'\] need experts \['woodchair'\]"):
        mix.expert_index(torch.tensor([category_index("woodchair")]))


def test_missing_or_swapped_expert_checkpoint_is_a_clear_error(trained, tmp_path):
    run_dir, _ = trained
    with pytest.raises(FileNotFoundError, match=r"checkpoint of expert 'woodchair' not found: .*nope[/\\]policy.pt"):
        ExpertMixture.from_checkpoints({"trashcan": run_dir / "policy.pt", "woodchair": tmp_path / "nope/policy.pt"})
    with pytest.raises(CheckpointError, match="is the Stage-I 'trashcan' expert, given as 'woodchair'"):
        ExpertMixture.from_checkpoints({"woodchair": run_dir / "policy.pt"})
    with pytest.raises(FileNotFoundError, match=r"expert 'locomotion' not found: .*locomotion[/\\]policy.pt"):
        ExpertMixture.from_dir(tmp_path, ("locomotion",))


def test_tanh_actor_mean_stays_in_unit_range_for_huge_inputs():
    torch.manual_seed(0)
    obs = TensorDict({"a": 1e6 * torch.randn(256, 7)}, batch_size=[256])
    dist = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
    actor = TanhMLPModel(obs, {"actor": ["a"]}, "actor", 29, hidden_dims=[16], distribution_cfg=dist)
    mean = actor(obs)  # (256, 29) the deterministic action
    assert mean.abs().max() <= 1.0 and mean.abs().max() > 0.99  # saturated, yet bounded
    actor(obs, stochastic_output=True)
    assert torch.equal(actor.output_mean, mean)  # the Gaussian is centred on the bounded mean
