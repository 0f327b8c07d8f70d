"""ONNX export of the skill-token stack (a Stage-II prior or a Stage-III π_φ with the frozen decoder) as one graph.

Graph (B dynamic; sizes from the checkpoint; ``SkillTokenPolicy`` is the torch model it is traced from):

    proprio_history (B, H·P) → s^prop history (B, H, P), oldest frame first
    context (B, C + M)       → {modality: (B, ...)}, δ (B, M)           (``unpack_context``)
    token head, one pass of (2 + M)·B rows: [δ, none, each modality alone] (context tokenizers + transformer)
    logits (B, K) = ℓ_cfg (``cfg_combine``, w = guidance_weight)  if guidance_weight > 0
                  = ℓ(δ), the conditional logits                  otherwise
    tokens (B,)   = argmax(logits + max(temperature, 0) · g),  g = −log(−log u),  u = ``uniform`` (B, K)
    actions (B, 29) = D_ψ(s^prop_t, e_tokens)                     (frozen decoder + codebook, current frame)

Sampling is the Gumbel-max trick: for T > 0, argmax(ℓ + T·g) = argmax(ℓ/T + g) is a sample of softmax(ℓ/T)
(the distribution ``SkillTokenPolicy.act`` samples with ``torch.multinomial``); T <= 0 gives argmax ℓ, the noise
ignored. The noise is a graph input, not an ONNX random op (``RandomUniform`` / ``Multinomial``): the graph is a
pure function, so onnxruntime can be checked against torch token for token, and the caller owns the RNG (any
uniform generator; fixed noise reproduces an episode). ``uniform`` is U(0, 1) rather than Gumbel noise so the
caller needs no transform; it is clipped into (0, 1) inside.
Inputs ``guidance_weight`` and ``temperature`` are 0-d float32 (one w for every active modality, as
``SkillTokenPolicy``); the guided rows are computed whatever w is (cost (2 + M)× one conditional pass).
Metadata: ``chip.export.onnx.robot_metadata`` (joint order, action scale, default pose, control rate, gains),
the observation schema of the two groups with the context layout, token / codebook sizes, defaults and provenance
(``skill_token_metadata``).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch

from chip.context.packing import context_width
from chip.export.onnx import (
    ACTIONS_MEANING,
    ONNX_SCHEMA_VERSION,
    SKILL_TOKEN_ONNX_KIND,
    git_commit,
    provenance,
    refuse_foreign_output,
    robot_metadata,
    write_graph,
)
from chip.models.prior import InteractionPrior, cfg_combine, cfg_masks
from chip.policies.skill_token import CONTEXT_GROUP, HISTORY_GROUP, SkillTokenPolicy
from chip.utils.checkpoint import CheckpointError, load_checkpoint, written_kind
from chip.utils.kinds import STAGE2_KIND, STAGE3_KIND

INPUT_NAMES = (HISTORY_GROUP, CONTEXT_GROUP, "guidance_weight", "temperature", "uniform")
OUTPUT_NAMES = ("actions", "tokens", "logits")
SKILL_TOKEN_KINDS = (STAGE2_KIND, STAGE3_KIND)  # checkpoints this module exports


def guided_logits(
    head: InteractionPrior, hist: torch.Tensor, ctx: dict[str, torch.Tensor], avail: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """(B, K): ``guided_logits(head, …, weight)`` where ``weight`` () > 0, else ``head(hist, ctx, avail)``; one pass
    over the (2 + M)·B rows [δ, ``cfg_masks(δ)``]. hist (B, H, P), ctx {modality: (B, ...)}, avail δ (B, M)."""
    b, m = avail.shape
    rows = torch.cat((avail, cfg_masks(avail)))  # ((2 + M)·B, M)
    rep = lambda t: t.repeat(2 + m, *([1] * (t.dim() - 1)))  # noqa: E731
    logits = head(rep(hist), {k: rep(v) for k, v in ctx.items()}, rows, drop=False).view(2 + m, b, -1)
    guided = cfg_combine(logits[1:], avail, weight.expand(m))
    return torch.where(weight > 0, guided, logits[0])


def gumbel_noise(uniform: torch.Tensor) -> torch.Tensor:
    """Standard Gumbel noise −log(−log u) of u (..., K) in [0, 1], clipped into the open interval (finite)."""
    info = torch.finfo(uniform.dtype)
    return -torch.log(-torch.log(uniform.clamp(info.tiny, 1 - info.eps / 2)))


def gumbel_max_tokens(logits: torch.Tensor, temperature: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
    """Tokens (B,) of logits (B, K): argmax(ℓ + T·g), a sample of softmax(ℓ / T) for T > 0, argmax ℓ for T <= 0."""
    return (logits + temperature.clamp(min=0) * gumbel_noise(uniform)).argmax(-1)


class SkillTokenGraph(torch.nn.Module):
    """A ``SkillTokenPolicy`` as a function of ``INPUT_NAMES`` → ``OUTPUT_NAMES`` (see the module docstring)."""

    def __init__(self, policy: SkillTokenPolicy) -> None:
        super().__init__()
        self.policy = copy.deepcopy(policy).cpu().eval()

    def forward(
        self,
        proprio_history: torch.Tensor,
        context: torch.Tensor,
        guidance_weight: torch.Tensor,
        temperature: torch.Tensor,
        uniform: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        hist, ctx, avail = self.policy.inputs({HISTORY_GROUP: proprio_history, CONTEXT_GROUP: context})
        logits = guided_logits(self.policy.head, hist, ctx, avail, guidance_weight)  # (B, K)
        tokens = gumbel_max_tokens(logits, temperature, uniform)  # (B,)
        return self.policy.decode(hist, tokens), tokens, logits  # (B, 29), (B,), (B, K)


def observation_schema(ckpt: dict, policy: SkillTokenPolicy) -> dict[str, dict]:
    """The two observation groups: terms and size (the checkpoint's task-env ``obs_schema`` where it has them,
    a Stage-II checkpoint has not), the history's frame layout, the packed context's layout and the BPS points."""
    stored = ckpt.get("obs_schema") or {}
    schema, h, p = policy.schema, policy.history, policy.prop_dim
    groups = {
        HISTORY_GROUP: {"terms": ["proprio"], "size": h * p},  # the proprio term, history_length H
        CONTEXT_GROUP: {"terms": ["skill_context"], "size": context_width(schema)},
    }
    for g, entry in groups.items():
        if g in stored:
            if int(stored[g]["size"]) != entry["size"]:
                raise CheckpointError(
                    f"checkpoint obs_schema[{g!r}] has size {stored[g]['size']}; the token head reads {entry['size']}"
                )
            entry["terms"] = list(stored[g]["terms"])
    frame = stored.get("proprio", {}).get("terms")
    groups[HISTORY_GROUP].update(
        shape=[h, p],
        frames=h,
        frame_size=p,
        frame_terms=list(frame) if frame else None,
        order="oldest frame first; the last is the current s^prop_t",
    )
    layout, offset = [], 0
    for name in schema.names:
        layout.append({"name": name, "shape": list(schema.shape(name)), "offset": offset, "size": schema.dim(name)})
        offset += schema.dim(name)
    groups[CONTEXT_GROUP].update(
        modalities=layout,
        availability={
            "names": list(schema.names),
            "offset": offset,
            "size": len(schema.names),
            "meaning": "delta_m: 1 = modality m present, 0 = absent (its slice is ignored)",
        },
    )
    if "bps" in schema.names and policy.bps is not None:  # the points the bps distances are measured from
        groups[CONTEXT_GROUP]["bps"] = {
            "points": policy.bps.points.cpu().double().tolist(),
            "cap": policy.bps.cap,
            "meaning": "B_m = min(min_k |p_root + R(q_root) beta_m - s_k|, cap)",
        }
    return groups


def skill_token_metadata(ckpt: dict, policy: SkillTokenPolicy, checkpoint_path: Path, commit: str) -> dict:
    """Everything a deployment needs beside the weights (see the module docstring)."""
    obs = observation_schema(ckpt, policy)
    k, stage3 = policy.head.cfg.n_codes, ckpt.get("kind") == STAGE3_KIND
    batch = "batch"
    return {
        "kind": SKILL_TOKEN_ONNX_KIND,
        "schema_version": ONNX_SCHEMA_VERSION,
        "obs_schema": obs,
        "inputs": [
            {"name": HISTORY_GROUP, "shape": [batch, obs[HISTORY_GROUP]["size"]], "dtype": "float32"},
            {"name": CONTEXT_GROUP, "shape": [batch, obs[CONTEXT_GROUP]["size"]], "dtype": "float32"},
            {
                "name": "guidance_weight",
                "shape": [],
                "dtype": "float32",
                "meaning": "classifier-free guidance weight w (every active modality); <= 0: conditional logits",
            },
            {"name": "temperature", "shape": [], "dtype": "float32", "meaning": "sampling temperature; <= 0: argmax"},
            {
                "name": "uniform",
                "shape": [batch, k],
                "dtype": "float32",
                "meaning": "U(0, 1) noise of the Gumbel-max sample (ignored when temperature <= 0)",
            },
        ],
        "outputs": [
            {"name": "actions", "shape": [batch, 29], "dtype": "float32", "meaning": ACTIONS_MEANING},
            {"name": "tokens", "shape": [batch], "dtype": "int64", "meaning": "the skill token decoded"},
            {"name": "logits", "shape": [batch, k], "dtype": "float32", "meaning": "token logits (guided if w > 0)"},
        ],
        **robot_metadata(ckpt),
        "n_codes": k,
        "codebook_size": int(policy.student.cfg.vq.n_codes),
        "code_dim": int(policy.student.cfg.vq.dim),
        "history": policy.history,
        "prop_dim": policy.prop_dim,
        "context_modalities": list(policy.schema.names),
        "defaults": {"temperature": policy.temperature, "guidance_weight": policy.guidance_weight},
        "token_head": "pi_phi (Stage III, post-trained)" if stage3 else "prior p_theta (Stage II)",
        "source_kind": ckpt.get("kind"),
        "task": ckpt.get("task") if stage3 else None,
        **provenance(ckpt, checkpoint_path, commit),
    }


def export_skill_token(checkpoint: str | Path, output: str | Path, commit: str | None = None) -> Path:
    """Write the skill-token graph (with metadata) of a ``chip.stage3`` or ``chip.stage2`` checkpoint to ``output``
    (atomically). Refuses (``OutputExists``) an ``output`` that exists and is not a graph an export wrote."""
    checkpoint, output = Path(checkpoint), Path(output)
    refuse_foreign_output(output, SKILL_TOKEN_ONNX_KIND)
    kind = written_kind(checkpoint) if checkpoint.is_file() else STAGE3_KIND  # a missing file: load says so
    if kind not in SKILL_TOKEN_KINDS:
        raise CheckpointError(
            f"checkpoint {checkpoint} is of kind {kind!r}; the skill-token export reads "
            f"{STAGE3_KIND!r} or {STAGE2_KIND!r}"
        )
    ckpt = load_checkpoint(checkpoint, kind)
    policy = SkillTokenPolicy.from_state(ckpt, "cpu")
    if policy.head.cfg.n_codes != policy.student.cfg.vq.n_codes:
        raise CheckpointError(
            f"checkpoint {checkpoint}: the token head has {policy.head.cfg.n_codes} logits, the "
            f"codebook {policy.student.cfg.vq.n_codes} codes"
        )
    meta = skill_token_metadata(ckpt, policy, checkpoint, git_commit() if commit is None else commit)
    k, batch = policy.head.cfg.n_codes, torch.export.Dim("batch")
    dummy = (
        torch.zeros(2, policy.history * policy.prop_dim),
        torch.zeros(2, context_width(policy.schema)),
        torch.tensor(0.0),
        torch.tensor(0.0),
        torch.full((2, k), 0.5),
    )
    doc = (
        f"CHIP skill-token stack, {meta['token_head']} (iteration {meta['iteration']}): proprio_history, "
        "context, guidance_weight, temperature, uniform -> actions, tokens, logits; see metadata_props"
    )
    return write_graph(
        SkillTokenGraph(policy).eval(),
        dummy,
        list(INPUT_NAMES),
        list(OUTPUT_NAMES),
        ({0: batch}, {0: batch}, None, None, {0: batch}),
        meta,
        doc,
        output,
    )


# ------------------------------------------------------------------------------------------- verification
def random_inputs(policy: SkillTokenPolicy, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Observation groups and noise (float32) reproducible from ``seed``: a standard-normal history and context
    (modality slices), each δ_m set with probability 0.6, ``uniform`` U(0, 1)."""
    rng = np.random.default_rng(seed)
    m, k = len(policy.schema.names), policy.head.cfg.n_codes
    context = rng.standard_normal((batch, context_width(policy.schema))).astype(np.float32)
    context[:, -m:] = rng.random((batch, m)) < 0.6
    return {
        HISTORY_GROUP: rng.standard_normal((batch, policy.history * policy.prop_dim)).astype(np.float32),
        CONTEXT_GROUP: context,
        "uniform": rng.random((batch, k)).astype(np.float32),
    }


def torch_reference(
    policy: SkillTokenPolicy, inputs: dict[str, np.ndarray], guidance_weight: float, temperature: float
) -> tuple[np.ndarray, np.ndarray]:
    """(actions (B, 29), tokens (B,)) of ``policy`` in torch, not through the graph: ``policy.act`` at
    temperature 0; for T > 0 the textbook Gumbel-max sample argmax(ℓ/T + g) of ``policy.logits`` with the same
    noise."""
    obs = {g: torch.from_numpy(inputs[g]) for g in (HISTORY_GROUP, CONTEXT_GROUP)}
    saved = policy.temperature, policy.guidance_weight
    policy.temperature, policy.guidance_weight = 0.0, float(guidance_weight)
    try:
        with torch.no_grad():
            hist, ctx, avail = policy.inputs(obs)
            logits = policy.logits(hist, ctx, avail)  # (B, K)
            if temperature <= 0:
                return policy.act(obs).numpy(), logits.argmax(-1).numpy()
            tokens = (logits / temperature + gumbel_noise(torch.from_numpy(inputs["uniform"]))).argmax(-1)
            return policy.decode(hist, tokens).numpy(), tokens.numpy()
    finally:
        policy.temperature, policy.guidance_weight = saved


def compare_with_torch(
    path: str | Path,
    policy: SkillTokenPolicy,
    inputs: dict[str, np.ndarray],
    cases: tuple[tuple[float, float], ...] = ((0.0, 0.0), (2.0, 0.0), (0.0, 1.0), (2.0, 0.05)),
) -> dict[str, float]:
    """onnxruntime (CPU) against ``torch_reference`` for each (guidance_weight, temperature) of ``cases``:
    ``token_mismatches`` (count over cases × batch), ``max_action_diff`` (max |Δaction| where the tokens agree),
    ``samples`` (cases × batch)."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    mismatches, diff, samples = 0, 0.0, 0
    for w, t in cases:
        feed = {**inputs, "guidance_weight": np.array(w, np.float32), "temperature": np.array(t, np.float32)}
        actions, tokens, _ = session.run(list(OUTPUT_NAMES), feed)
        ref_actions, ref_tokens = torch_reference(policy, inputs, w, t)
        same = tokens == ref_tokens
        mismatches, samples = mismatches + int((~same).sum()), samples + len(tokens)
        if same.any():
            diff = max(diff, float(np.abs(actions[same] - ref_actions[same]).max()))
    return {"token_mismatches": mismatches, "max_action_diff": diff, "samples": samples}
