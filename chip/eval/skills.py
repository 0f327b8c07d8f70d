"""A look inside the Stage-II skill space (issue 21 §4): how the student's codebook and the prior use the K codes.

Statistics (pure functions of code assignments; ``counts`` = a code histogram (K,)):
usage        codes with at least one assignment, as a count and a fraction of K
perplexity   exp(H(p)), p = counts / Σ counts (0 · log 0 = 0): 1 for one code, k for k codes used uniformly
dead codes   codes with no assignment in the inspected samples (the training's own restart rule, EMA count below
             ``dead_threshold``, cannot be read back afterwards: a restarted code gets N_k := threshold, see
             ``ema_usage``)
histograms   per motion category of each sample's clip and per context modality present (δ_m = 1), plus
             ``no context`` for samples without any modality

Rollouts (given an env built by the caller): ``collect_codes`` steps the reference-conditioned student over clips
and records its tokens (and the prior's argmax tokens); ``decode_from_stand`` holds one token per world from the
G1 stand keyframe at rest (an env of ``chip.envs.stand``) and records what the decoder D_ψ does with it. Figures:
matplotlib
(Agg). ``REPORT_KIND`` is the report's ``kind``.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

REPORT_KIND = "chip.eval.skills"
NO_CONTEXT = "no context"
# the codebook statistics Stage II logs per iteration (chip.stages.stage2.train: Distillation.update → TensorBoard)
HISTORY_TAGS = (
    "Stage2/perplexity",
    "Stage2/codes_used",
    "Stage2/active_codes",
    "Stage2/restarted_codes",  # codes restarted in the iteration's last VQ update
    "Stage2/perplexity_iteration",
    "Stage2/codes_used_iteration",
)  # the iteration's whole histogram


# ------------------------------------------------------------------------------------------- statistics
def code_counts(codes: torch.Tensor, n_codes: int) -> torch.Tensor:
    """Histogram (K,) long of codes (B,) in [0, K)."""
    codes = codes.reshape(-1).long()
    if codes.numel() and (int(codes.min()) < 0 or int(codes.max()) >= n_codes):
        raise ValueError(f"codes must lie in [0, {n_codes}); got [{int(codes.min())}, {int(codes.max())}]")
    return torch.bincount(codes, minlength=n_codes)


def perplexity(counts: torch.Tensor) -> float | None:
    """exp(entropy) of the histogram ``counts`` (K,); None without samples."""
    total = float(counts.sum())
    if total <= 0:
        return None
    p = counts.double() / total
    p = p[p > 0]
    return float(torch.exp(-(p * p.log()).sum()))


def dead_codes(counts: torch.Tensor) -> list[int]:
    """Codes with no assignment."""
    return (counts == 0).nonzero().flatten().tolist()


def usage_summary(counts: torch.Tensor, top: int = 10) -> dict:
    """Samples, codes used (count, fraction of K), perplexity (and as a fraction of K), dead codes, the ``top``
    most used codes with their share, and the histogram itself."""
    k, total = counts.numel(), int(counts.sum())
    used = int((counts > 0).sum())
    ppl = perplexity(counts)
    order = torch.argsort(counts, descending=True, stable=True)[: min(top, used)]
    return {
        "samples": total,
        "codes_used": used,
        "usage_fraction": used / k,
        "perplexity": ppl,
        "perplexity_fraction": None if ppl is None else ppl / k,
        "dead_codes": dead_codes(counts),
        "num_dead_codes": k - used,
        "top_codes": [{"code": int(c), "share": int(counts[c]) / total} for c in order.tolist()],
        "counts": counts.tolist(),
    }


def histograms_by_group(codes: torch.Tensor, groups: torch.Tensor, names: list[str], n_codes: int) -> dict:
    """{names[g]: counts (K,)} of codes (B,) split by group index (B,) long; groups without samples left out."""
    return {names[g]: code_counts(codes[groups == g], n_codes) for g in groups.unique().tolist()}


def histograms_by_modality(codes: torch.Tensor, avail: torch.Tensor, names: list[str], n_codes: int) -> dict:
    """{modality: counts (K,)} over the samples where it is present (avail (B, M) bool, names in schema order),
    and ``NO_CONTEXT`` over those with none; a modality never present is left out."""
    out = {name: code_counts(codes[avail[:, i]], n_codes) for i, name in enumerate(names) if bool(avail[:, i].any())}
    none = ~avail.any(-1)
    if bool(none.any()):
        out[NO_CONTEXT] = code_counts(codes[none], n_codes)
    return out


def ema_usage(ema_count: torch.Tensor, dead_threshold: float) -> dict:
    """What the checkpoint's EMA assignment counts N_k (K,) say about the last training updates: the perplexity
    of N_k / Σ N_k, and the codes restarted in the last update (the dead-code rule sets N_k := threshold
    exactly; a code that kept winning has N_k ≠ threshold). Every code is at or above the threshold after an
    update, so ``EMAQuantizer.active_codes()`` (and Stage II's logged ``active_codes``) is always K."""
    restarted = (ema_count == dead_threshold).nonzero().flatten().tolist() if dead_threshold > 0 else []
    return {
        "ema_perplexity": perplexity(ema_count.clamp(min=0)),
        "restarted_last_update": len(restarted),
        "restarted_codes": restarted,
        "ema_count_min": float(ema_count.min()),
        "ema_count_max": float(ema_count.max()),
    }


def round_robin(categories: torch.Tensor) -> torch.Tensor:
    """Clip indices (C,) taking the first clip of each category in turn, then the second, ... (categories (C,)
    long in library order), so any prefix covers the categories evenly."""
    rank = torch.zeros_like(categories)
    for c in categories.unique():
        where = (categories == c).nonzero().flatten()
        rank[where] = torch.arange(where.numel(), device=categories.device)
    return torch.argsort(rank * (int(categories.max()) + 1) + categories, stable=True)


def tensorboard_history(run_dir: str | Path, tags: tuple[str, ...] = HISTORY_TAGS) -> dict | None:
    """{tag: {"steps": [...], "values": [...]}} of ``tags`` from the run directory's TensorBoard events (all event
    files; a re-logged step of a resumed run keeps its newest value); None when the directory has no event file
    or none of the tags."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = Path(run_dir)
    if not any(run_dir.glob("events.out.tfevents.*")):
        return None
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    found = set(acc.Tags()["scalars"])
    out = {}
    for tag in tags:
        if tag in found:
            by_step = {e.step: e.value for e in acc.Scalars(tag)}
            out[tag] = {"steps": sorted(by_step), "values": [by_step[s] for s in sorted(by_step)]}
    return out or None


# ------------------------------------------------------------------------------------------- rollouts
@torch.inference_mode()
def collect_codes(env, student, prior, input_fn, clip_ids: torch.Tensor, steps: int, progress=None) -> dict:
    """The student's tokens on the states it visits tracking ``clip_ids`` (indices into ``env.lib``) from their
    starts for ``steps`` control steps, ``env.num_envs`` clips at a time; an env whose episode ends (clip end,
    early termination) restarts its own clip from the start, so every clip gives exactly ``steps`` samples.

    ``env``: a tracking env with the prior's observation groups (``TrackingEnv(..., context=, history=)``, the
    prior's history length); ``input_fn(obs)`` → o^E (N, O). ``prior``: also its argmax token with every present
    modality (None: skipped). Returns {"codes", "prior_codes" (or None), "clip", "category", "avail"} over the B
    samples: (B,) long each, δ (B, M) bool. ``progress(n)``: n steps done."""
    from chip.context.packing import unpack_context
    from chip.policies.skill_token import CONTEXT_GROUP, token_head_inputs

    n, dev, schema = env.num_envs, env.device, env.command.context.schema
    rows: dict[str, list] = {"codes": [], "prior_codes": [], "clip": [], "category": [], "avail": []}
    for start in range(0, clip_ids.numel(), n):
        wave = clip_ids[start : start + n].to(dev)
        real = wave.numel()
        clips = wave[torch.arange(n, device=dev) % real]  # the wave padded by repeating its clips
        obs = env.reset_to(torch.arange(n, device=dev), clips, torch.zeros(n, device=dev))
        for _ in range(steps):
            o_e = input_fn(obs)
            avail = unpack_context(obs[CONTEXT_GROUP], schema)[1]
            rows["codes"].append(student.codes(o_e)[:real])
            rows["clip"].append(env.clip_ids[:real].clone())
            rows["category"].append(env.lib.clip_category[env.clip_ids][:real])
            rows["avail"].append(avail[:real])
            if prior is not None:
                hist, ctx, avail = token_head_inputs(obs, schema, prior.cfg.history)
                rows["prior_codes"].append(prior(hist, ctx, avail, drop=False).argmax(-1)[:real])
            obs, _, dones, _ = env.step(student(o_e, obs["proprio"])[0])
            ended = dones.nonzero().flatten()
            if ended.numel():  # the env's reset sampled a clip and time: back to the start of this env's own clip
                obs = env.reset_to(ended, clips[ended], torch.zeros(ended.numel(), device=dev))
            if progress is not None:
                progress(1)
    cat = lambda k: torch.cat(rows[k]).cpu() if rows[k] else None  # noqa: E731
    return {k: cat(k) for k in rows}


@torch.inference_mode()
def decode_from_stand(env, student, tokens: torch.Tensor, steps: int, capture=None, progress=None) -> dict:
    """World i holds token ``tokens[i]`` for ``steps`` control steps from the stand keyframe: action
    u = D_ψ(s^prop_t, e_token) every step. ``env``: a ``stand_env`` of len(tokens) worlds. ``capture(step)`` is
    called at step 0 (the start) and after each step. Returns "prop" (T, N, P) and "actions" (T, N, A) of each
    step, "body_pos" (T + 1, N, 30, 3) and "root_quat" (T + 1, N, 4) from the start on, "joint_vel" (T, N, 29)
    after each step, "failed" (N,) bool (a world the simulator flagged: it restarted from the stand)."""
    n = tokens.numel()
    if env.num_envs != n:
        raise ValueError(f"decode_from_stand: {n} tokens for an env of {env.num_envs} worlds")
    obs = env.reset_and_observe(torch.arange(n, device=env.device))
    out = {
        "prop": [],
        "actions": [],
        "body_pos": [env.sim.body_pos_w.clone()],
        "root_quat": [env.sim.root_quat.clone()],
        "joint_vel": [],
    }
    failed = torch.zeros(n, dtype=torch.bool, device=env.device)
    if capture is not None:
        capture(0)
    for t in range(steps):
        prop = obs["proprio"]
        action = student.decode(prop, tokens.to(env.device))
        out["prop"].append(prop.clone())
        out["actions"].append(action.clone())
        obs, _, dones, _ = env.step(action)
        failed |= env.last_terminated
        out["body_pos"].append(env.sim.body_pos_w.clone())
        out["root_quat"].append(env.sim.root_quat.clone())
        out["joint_vel"].append(env.sim.joint_vel.clone())
        if capture is not None:
            capture(t + 1)
        if progress is not None:
            progress(1)
    return {**{k: torch.stack(v).cpu() for k, v in out.items()}, "failed": failed.cpu()}


def token_motion(rollout: dict, dt: float, fall_height: float = 0.4) -> list[dict]:
    """Per world of a ``decode_from_stand`` rollout: pelvis height at the end and its minimum, fell (pelvis
    below ``fall_height`` at some step, or a failed world), planar pelvis displacement start → end (world
    frame; the stand faces +x), heading change (yaw of the pelvis's x axis, wrapped to [−π, π)), mean |joint
    velocity| and mean |action|."""
    from chip.utils.rotations import quat_apply

    pelvis, quat = rollout["body_pos"][:, :, 0], rollout["root_quat"]  # (T + 1, N, 3), (T + 1, N, 4)
    forward = quat_apply(quat, torch.tensor([1.0, 0.0, 0.0]).expand(*quat.shape[:-1], 3))  # (T + 1, N, 3)
    yaw = torch.atan2(forward[..., 1], forward[..., 0])  # (T + 1, N)
    rows = []
    for i in range(pelvis.shape[1]):
        z, move = pelvis[:, i, 2], pelvis[-1, i, :2] - pelvis[0, i, :2]
        rows.append(
            {
                "fell": bool(rollout["failed"][i]) or bool((z < fall_height).any()),
                "final_pelvis_height_m": float(z[-1]),
                "min_pelvis_height_m": float(z.min()),
                "displacement_xy_m": float(move.norm()),
                "displacement_x_m": float(move[0]),
                "displacement_y_m": float(move[1]),
                "heading_change_rad": _wrap(float(yaw[-1, i] - yaw[0, i])),
                "mean_joint_speed_rad_s": float(rollout["joint_vel"][:, i].abs().mean()),
                "mean_abs_action": float(rollout["actions"][:, i].abs().mean()),
                "duration_s": (pelvis.shape[0] - 1) * dt,
            }
        )
    return rows


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def skeleton_parents(world) -> list[int]:
    """Parent index (into ``g1.BODY_NAMES``) of each robot body of a ``chip.sim`` world; −1 for the root."""
    index = {int(b): i for i, b in enumerate(world.robot_body_ids)}
    return [index.get(int(world.model.body_parentid[b]), -1) for b in world.robot_body_ids]


# ------------------------------------------------------------------------------------------- figures
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_usage(counts: dict[str, torch.Tensor], out: Path) -> Path:
    """Code share by rank (log scale, one line per source, e.g. student / prior) and the student's share by
    code index, dead codes marked."""
    plt = _pyplot()
    fig, (rank_ax, index_ax) = plt.subplots(1, 2, figsize=(12, 3.6))
    for name, c in counts.items():
        share = (c.double() / max(int(c.sum()), 1)).sort(descending=True).values
        used = int((c > 0).sum())
        rank_ax.plot(
            range(1, used + 1),
            share[:used].tolist(),
            lw=1.4,
            marker="o" if used < 20 else None,
            ms=3,
            label=f"{name}: {used}/{c.numel()} used, perplexity {perplexity(c) or 0:.1f}",
        )
    rank_ax.set(yscale="log", xlabel="code rank", ylabel="share of samples", title="code usage by rank")
    rank_ax.legend(fontsize=8)
    rank_ax.grid(alpha=0.3)
    name, c = next(iter(counts.items()))
    k = c.numel()
    _bars(index_ax, c)
    dead = dead_codes(c)
    if dead:
        index_ax.plot(dead, [0.0] * len(dead), "|", color="C3", ms=8, label=f"dead ({len(dead)})")
        index_ax.legend(fontsize=8)
    index_ax.set(xlim=(-0.5, k - 0.5), xlabel="code index", ylabel="share", title=f"{name} tokens by code")
    fig.tight_layout()
    return _save(fig, out)


def plot_histograms(groups: dict[str, torch.Tensor], title: str, out: Path) -> Path:
    """One row per group: the share of each code (K bars), its sample count, codes used and perplexity."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(groups), 1, figsize=(12, 1.5 + 1.3 * len(groups)), squeeze=False, sharex=True)
    for ax, (name, c) in zip(axes[:, 0], groups.items()):
        _bars(ax, c)
        ax.set_ylabel("share", fontsize=8)
        ax.set_title(
            f"{name}: {int(c.sum())} samples, {int((c > 0).sum())} codes used, perplexity {perplexity(c) or 0:.1f}",
            fontsize=9,
            loc="left",
        )
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("code index")
    axes[-1, 0].set_xlim(-0.5, next(iter(groups.values())).numel() - 0.5)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, out)


def plot_history(history: dict | None, checkpoints: list[dict], n_codes: int, out: Path) -> Path:
    """Codebook perplexity, codes used and restarted codes per iteration (TensorBoard ``history``) and the
    EMA-count perplexity and last-update restarts of each saved checkpoint (``checkpoints``)."""
    plt = _pyplot()
    fig, (ppl_ax, used_ax) = plt.subplots(1, 2, figsize=(12, 3.4))
    history = history or {}
    for tag, ax, label in (
        ("Stage2/perplexity", ppl_ax, "batch perplexity (logged)"),
        ("Stage2/codes_used", used_ax, "codes used per batch (logged)"),
        ("Stage2/perplexity_iteration", ppl_ax, "perplexity of the iteration's codes (logged)"),
        ("Stage2/codes_used_iteration", used_ax, "codes used in the iteration (logged)"),
        ("Stage2/restarted_codes", used_ax, "codes restarted at the last update (logged)"),
    ):
        if tag in history:
            ax.plot(history[tag]["steps"], history[tag]["values"], lw=1.2, label=label)
    if checkpoints:
        its = [c["iteration"] for c in checkpoints]
        ppl_ax.plot(
            its,
            [c["ema_perplexity"] for c in checkpoints],
            "o-",
            ms=3,
            lw=1,
            label="EMA-count perplexity (checkpoints)",
        )
        used_ax.plot(
            its,
            [c["restarted_last_update"] for c in checkpoints],
            "o-",
            ms=3,
            lw=1,
            label="codes restarted at the last update (checkpoints)",
        )
    for ax, name in ((ppl_ax, "perplexity"), (used_ax, "codes")):
        ax.axhline(n_codes, color="grey", lw=0.8, ls="--")
        ax.set(xlabel="iteration", ylabel=name)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    ppl_ax.set_title(f"codebook perplexity over training (K = {n_codes})", fontsize=10)
    used_ax.set_title("codes used / restarted over training", fontsize=10)
    fig.tight_layout()
    return _save(fig, out)


def plot_token_rollouts(
    body_pos: torch.Tensor,
    parents: list[int],
    tokens: list[int],
    motions: list[dict],
    frame_steps: list[int],
    dt: float,
    out: Path,
) -> Path:
    """One panel per token: the G1 skeleton seen from the side (world x–z) at ``frame_steps`` of a
    ``decode_from_stand`` rollout (body_pos (T + 1, N, 30, 3)), coloured purple (start) → yellow (end); the
    pelvis path dashed."""
    plt = _pyplot()
    n = len(tokens)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        for j, t in enumerate(frame_steps):
            p, colour = body_pos[t, i], cmap(j / max(len(frame_steps) - 1, 1))
            for b, parent in enumerate(parents):
                if parent >= 0:
                    ax.plot([p[parent, 0], p[b, 0]], [p[parent, 2], p[b, 2]], color=colour, lw=1.4)
        ax.plot(body_pos[:, i, 0, 0], body_pos[:, i, 0, 2], "k--", lw=0.7)
        m = motions[i]
        ax.set_title(
            f"token {tokens[i]}: Δxy {m['displacement_xy_m']:.2f} m, Δyaw "
            f"{math.degrees(m['heading_change_rad']):.0f}°{', fell' if m['fell'] else ''}",
            fontsize=8,
        )
        ax.set_aspect("equal")
        ax.set_ylim(-0.05, 1.6)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    times = ", ".join(f"{t * dt:.2f}" for t in frame_steps)
    fig.suptitle(
        f"each token decoded from the stand keyframe (side view, x forward, z up; frames at {times} s, "
        "purple → yellow)",
        fontsize=9,
    )
    fig.tight_layout()
    return _save(fig, out)


def plot_contact_sheet(frames: list[list], tokens: list[int], times: list[float], out: Path) -> Path:
    """Rendered frames, one row per token (``frames[i]``: images (H, W, 3) at ``times``)."""
    plt = _pyplot()
    rows, cols = len(tokens), len(times)
    fig, axes = plt.subplots(rows, cols, figsize=(1.9 * cols, 1.9 * rows), squeeze=False)
    for i in range(rows):
        for j in range(cols):
            ax = axes[i, j]
            ax.imshow(frames[i][j])
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"{times[j]:.2f} s", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"token {tokens[i]}", fontsize=8)
    fig.tight_layout(pad=0.3)
    return _save(fig, out)


def _bars(ax, counts: torch.Tensor) -> None:
    """The share of each code as one filled step artist (K bars of width 1; fast for K = 1024)."""
    k = counts.numel()
    share = (counts.double() / max(int(counts.sum()), 1)).tolist()
    ax.stairs(share, [i - 0.5 for i in range(k + 1)], fill=True, color="C0")


def _save(fig, out: Path) -> Path:
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
