"""ONNX export of a Stage-I expert: one graph from its observation groups to its deterministic action.

Graph   inputs ``proprio`` (B, 96), ``reference`` (B, 239), ``object`` (B, 22) (names and widths from the
        checkpoint's ``obs_schema``, in the actor's order) → concatenate → observation normaliser
        (x − μ) / (σ + ε) → MLP ending in tanh → ``actions`` (B, 29), the Gaussian mean; B is dynamic.
Targets the deployment side computes: q_target = default_joint_pos + action_scale ⊙ actions (rad, joint order
        ``joint_names``), tracked by a PD loop with gains ``kp`` / ``kd`` at ``control_rate_hz``.
Metadata ``metadata_props`` (each value a JSON string): ``kind``, ``schema_version``, ``obs_schema``,
        ``inputs``, ``joint_names``, ``action_scale``, ``default_joint_pos``, ``control_rate_hz``,
        ``physics_dt_s``, ``decimation``, ``kp``, ``kd``, ``effort_limit``, ``expert``, ``iteration``,
        ``checkpoint_sha256``, ``commit``.
The Stage-II/III skill-token stack is ``chip.export.skill_token`` (kind ``SKILL_TOKEN_ONNX_KIND``); both use the
deployment metadata (``robot_metadata``) and the writer (``write_graph``) of this module.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import json
import logging
import subprocess
import warnings
from pathlib import Path

import numpy as np
import torch

from chip.policies.policy import Policy
from chip.robot import g1
from chip.utils.checkpoint import OutputExists, atomic_write_bytes, load_checkpoint, refuse_to_replace
from chip.utils.kinds import STAGE1_KIND

ONNX_KIND = "chip.onnx.stage1"  # metadata 'kind' of the Stage-I graphs written here
SKILL_TOKEN_ONNX_KIND = "chip.onnx.skill_token"  # ... and of the skill-token graphs (chip.export.skill_token)
ONNX_KINDS = (ONNX_KIND, SKILL_TOKEN_ONNX_KIND)  # graphs an export may replace
ONNX_SCHEMA_VERSION = 1
OPSET = 18
OUTPUT_NAME = "actions"


class ActorGraph(torch.nn.Module):
    """The deterministic Stage-I actor as a function of its observation groups (one tensor each, in order)."""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        actor = policy.actor
        self.normalizer = copy.deepcopy(actor.obs_normalizer).cpu().eval()  # Identity without normalisation
        self.mlp = copy.deepcopy(actor.mlp).cpu().eval()
        dist = actor.distribution
        self.mean = dist.as_deterministic_output_module() if dist is not None else torch.nn.Identity()

    def forward(self, *groups: torch.Tensor) -> torch.Tensor:  # each (B, size_g) -> (B, 29)
        return self.mean(self.mlp(self.normalizer(torch.cat(groups, dim=-1))))


def pd_gains() -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd), each (29,) in ``g1.JOINT_NAMES`` order, read from the G1 MJCF's position actuators."""
    import mujoco

    model = g1.load_model()
    joint_of = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(j)) for j in model.actuator_trnid[:, 0]]
    order = [joint_of.index(n) for n in g1.JOINT_NAMES]
    kp = model.actuator_gainprm[order, 0]
    kd = -model.actuator_biasprm[order, 2]  # position actuator: bias = −kp·q − kv·q̇
    return np.asarray(kp, dtype=float), np.asarray(kd, dtype=float)


def git_commit(repo: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the CHIP checkout (suffix ``-dirty`` with local changes), or 'unknown'."""
    repo = repo or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


ACTIONS_MEANING = "q_target = default_joint_pos + action_scale * actions"


def robot_metadata(ckpt: dict) -> dict[str, object]:
    """What turns the graph's actions (29) into joint targets, and at which rate: from the G1 model and the
    checkpoint's env config (``action_scale``, ``decimation``)."""
    env = ckpt.get("config", {}).get("env", {})
    decimation = int(env.get("decimation", 4))
    physics_dt = float(g1.load_model().opt.timestep)
    kp, kd = pd_gains()
    return {
        "joint_names": list(g1.JOINT_NAMES),
        "action_scale": (float(env.get("action_scale", 1.0)) * g1.EFFORT_RANGE).tolist(),
        "default_joint_pos": np.asarray(g1.DEFAULT_JOINT_POS, dtype=float).tolist(),
        "control_rate_hz": 1.0 / (physics_dt * decimation),
        "physics_dt_s": physics_dt,
        "decimation": decimation,
        "kp": kp.tolist(),
        "kd": kd.tolist(),
        "effort_limit": np.asarray(g1.EFFORT_LIMIT, dtype=float).tolist(),
    }


def provenance(ckpt: dict, checkpoint_path: Path, commit: str) -> dict[str, object]:
    """``iteration``, ``checkpoint_sha256`` and ``commit`` of an export."""
    return {
        "iteration": int(ckpt.get("iteration", -1)),
        "checkpoint_sha256": hashlib.sha256(checkpoint_path.read_bytes()).hexdigest(),
        "commit": commit,
    }


def export_metadata(ckpt: dict, policy: Policy, checkpoint_path: Path, commit: str) -> dict[str, object]:
    """Everything a deployment needs beside the weights (see the module docstring)."""
    schema = ckpt["obs_schema"]  # present: ``Policy.from_checkpoint`` refuses a checkpoint without it
    return {
        "kind": ONNX_KIND,
        "schema_version": ONNX_SCHEMA_VERSION,
        "obs_schema": {g: schema[g] for g in policy.obs_groups},
        "inputs": [{"name": g, "size": policy.obs_sizes[g]} for g in policy.obs_groups],
        "output": {"name": OUTPUT_NAME, "size": g1.NUM_JOINTS, "meaning": ACTIONS_MEANING},
        **robot_metadata(ckpt),
        "expert": policy.name,
        **provenance(ckpt, checkpoint_path, commit),
    }


def onnx_kind(path: str | Path) -> str | None:
    """The ``kind`` metadata of an ONNX file, or None (absent, unreadable, not ONNX, no ``kind``)."""
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception:  # noqa: BLE001 - not an ONNX file
        return None
    kinds = [json.loads(p.value) for p in model.metadata_props if p.key == "kind"]
    return kinds[0] if kinds and isinstance(kinds[0], str) else None


def refuse_foreign_output(path: str | Path, kind: str = ONNX_KIND) -> Path:
    """``OutputExists`` unless ``path`` is absent or an ONNX graph an export wrote (``ONNX_KINDS``); ``kind``:
    the graph about to be written (named in the message)."""
    path = Path(path)
    if path.suffix != ".onnx":
        raise OutputExists(f"output {path}: expected a file name ending in .onnx")
    if path.is_file() and not path.is_symlink() and onnx_kind(path) in ONNX_KINDS:
        return path
    return refuse_to_replace(path, kind, "output")


def read_metadata(path: str | Path) -> dict[str, object]:
    """The decoded ``metadata_props`` of an ONNX file."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: json.loads(p.value) for p in model.metadata_props}


@contextlib.contextmanager
def quiet_exporter():
    """Hide torch.onnx's progress lines, optional-op notes and deprecation warnings; shown again on failure."""
    log = logging.getLogger("torch.onnx")
    level, buf = log.level, io.StringIO()
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(buf):
            warnings.simplefilter("ignore")
            yield
    except Exception:
        print(buf.getvalue(), end="")
        raise
    finally:
        log.setLevel(level)


def write_graph(
    module: torch.nn.Module,
    dummy: tuple[torch.Tensor, ...],
    input_names: list[str],
    output_names: list[str],
    dynamic_shapes: tuple,
    meta: dict[str, object],
    doc: str,
    output: Path,
) -> Path:
    """Export ``module`` (eval, CPU) with ``torch.onnx.export(dynamo=True)`` at ``OPSET``, replace its metadata by
    ``meta`` (each value a JSON string), check it and write it to ``output`` atomically."""
    import onnx

    with quiet_exporter():
        program = torch.onnx.export(
            module,
            dummy,
            dynamo=True,
            opset_version=OPSET,
            verbose=False,
            input_names=input_names,
            output_names=output_names,
            dynamic_shapes=dynamic_shapes,
        )
    model = program.model_proto
    del model.metadata_props[:]
    for key, value in meta.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, json.dumps(value)
    model.doc_string = doc
    onnx.checker.check_model(model)
    return atomic_write_bytes(output, model.SerializeToString())


def export_stage1(checkpoint: str | Path, output: str | Path, commit: str | None = None) -> Path:
    """Write the ONNX graph (with metadata) of Stage-I checkpoint ``checkpoint`` to ``output`` (atomically).

    Refuses (``OutputExists``) an ``output`` that exists and is not a graph an export wrote.
    """
    checkpoint, output = Path(checkpoint), Path(output)
    refuse_foreign_output(output)
    ckpt = load_checkpoint(checkpoint, STAGE1_KIND)
    policy = Policy.from_checkpoint(checkpoint, "cpu")
    dummy = tuple(torch.zeros(2, policy.obs_sizes[g]) for g in policy.obs_groups)
    batch = torch.export.Dim("batch")
    meta = export_metadata(ckpt, policy, checkpoint, git_commit() if commit is None else commit)
    doc = (
        f"CHIP Stage-I expert '{policy.name}' (iteration {meta['iteration']}): observation groups -> "
        "deterministic action; see metadata_props"
    )
    return write_graph(
        ActorGraph(policy).eval(),
        dummy,
        list(policy.obs_groups),
        [OUTPUT_NAME],
        (tuple({0: batch} for _ in dummy),),
        meta,
        doc,
        output,
    )


def random_observations(policy: Policy, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Observation groups (B, size_g) float32, standard normal, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    return {g: rng.standard_normal((batch, policy.obs_sizes[g])).astype(np.float32) for g in policy.obs_groups}


def max_abs_difference(path: str | Path, policy: Policy, obs: dict[str, np.ndarray]) -> float:
    """max |onnxruntime(path)(obs) − policy.act(obs)| over the batch and the 29 actions, on the CPU."""
    import onnxruntime as ort
    from tensordict import TensorDict

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (onnx_actions,) = session.run([OUTPUT_NAME], obs)  # (B, 29)
    batch = next(iter(obs.values())).shape[0]
    td = TensorDict({g: torch.from_numpy(v) for g, v in obs.items()}, batch_size=[batch])
    torch_actions = policy.act(td.to(next(policy.actor.parameters()).device)).cpu().numpy()  # (B, 29)
    return float(np.abs(onnx_actions - torch_actions).max())
