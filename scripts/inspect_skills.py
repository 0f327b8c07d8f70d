#!/usr/bin/env python
"""A look inside a Stage-II skill space: how the codebook and the prior use their K codes (issue 21 §4).

    python scripts/inspect_skills.py checkpoint=runs/stage2/<stamp>/model_N.pt [out_dir=DIR] [clips=64]
        [steps=100] [num_envs=32] [tokens=3,17,42 | num_tokens=8] [decode_s=1.0] [frames=6] [render=auto]
        [prior=true] [corpus=PATH] [seed=0]

On the CPU, C MuJoCo backend. Writes to ``out_dir`` (default: ``<checkpoint dir>/skills_<checkpoint name>/``):
  skills.json               the report (``kind: chip.eval.skills``; statistics in ``chip.eval.skills``)
  training_history.png      codebook perplexity / codes used per iteration from the run dir's TensorBoard
                            events, and the EMA-count perplexity of every model_*.pt beside the checkpoint
  usage.png                 code share by rank (student, prior) and by code index with the dead codes
  tokens_by_category.png    the student's token histogram per motion category
  tokens_by_modality.png    ... per context modality present (and "no context")
  token_rollouts.png        each inspected token decoded for ``decode_s`` from the stand keyframe (skeleton)
  token_contact_sheet.png   the same rendered (offscreen GL: MUJOCO_GL=egl/osmesa; ``render=auto`` skips it
                            with the reason when none opens)
Samples: the reference-conditioned student tracks ``clips`` clips of the checkpoint's corpus (round robin over the
categories of its teachers; 0 = all) for ``steps`` control steps each (a clip that ends or fails restarts from its
start), recording its token each step (and the prior's argmax token given the context present). Inspected tokens:
``tokens=``, else the ``num_tokens`` most used.
Errors (missing file, wrong checkpoint kind, bad argument, foreign out_dir) print one ``error:`` line, exit 1.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIELDS = {
    "checkpoint": "",
    "out_dir": "",
    "corpus": "",
    "clips": "64",
    "steps": "100",
    "num_envs": "32",
    "tokens": "",
    "num_tokens": "8",
    "decode_s": "1.0",
    "frames": "6",
    "render": "auto",
    "prior": "true",
    "seed": "0",
}
INTEGERS = {"clips": 0, "steps": 1, "num_envs": 1, "num_tokens": 1, "frames": 2, "seed": 0}  # field: minimum
FIGURES = (
    "training_history.png",
    "usage.png",
    "tokens_by_category.png",
    "tokens_by_modality.png",
    "prior_tokens_by_modality.png",
    "token_rollouts.png",
    "token_contact_sheet.png",
)
REPORT = "skills.json"


class UsageError(ValueError):
    """A bad command-line argument or input file: one ``error:`` line."""


def parse_args(argv: list[str]) -> dict:
    """``key=value`` arguments over ``FIELDS``, typed; ``UsageError`` (one line) on anything else."""
    from chip.utils.config import ConfigError, key_value_args

    try:
        raw = key_value_args(argv, FIELDS)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    if not raw["checkpoint"]:
        raise UsageError("checkpoint=PATH is required (a Stage-II model_*.pt written by train.py stage=2)")
    args: dict = dict(raw)
    for key, low in INTEGERS.items():
        if not raw[key].isdigit() or int(raw[key]) < low:
            raise UsageError(f"field '{key}': expected an integer >= {low}, got {raw[key]!r}")
        args[key] = int(raw[key])
    try:
        args["decode_s"] = float(raw["decode_s"])
        if not (math.isfinite(args["decode_s"]) and args["decode_s"] > 0):
            raise ValueError
    except ValueError:
        raise UsageError(f"field 'decode_s': expected a number of seconds > 0, got {raw['decode_s']!r}") from None
    for key, allowed in (("render", ("auto", "true", "false")), ("prior", ("true", "false"))):
        if raw[key] not in allowed:
            raise UsageError(f"field '{key}': expected one of {list(allowed)}, got {raw[key]!r}")
    args["prior"] = raw["prior"] == "true"
    try:
        args["tokens"] = [int(t) for t in raw["tokens"].split(",") if t.strip()] if raw["tokens"] else []
    except ValueError:
        raise UsageError(f"field 'tokens': expected comma-separated code indices, got {raw['tokens']!r}") from None
    return args


# ------------------------------------------------------------------------------------------- inputs
def load_stage2(path: Path) -> dict:
    """The verified Stage-II checkpoint dict; ``UsageError`` naming what the file is otherwise."""
    from chip.utils.checkpoint import load_checkpoint, written_kind
    from chip.utils.kinds import STAGE1_KIND, STAGE3_KIND
    from chip.utils.kinds import STAGE2_KIND as CHECKPOINT_KIND

    if not path.is_file():
        near = sorted(p.name for p in path.parent.glob("*.pt")) if path.parent.is_dir() else []
        raise UsageError(f"checkpoint {path} not found" + (f"; checkpoints in {path.parent}: {near}" if near else ""))
    kind = written_kind(path)
    if kind != CHECKPOINT_KIND:
        what = {STAGE1_KIND: "a Stage-I expert", STAGE3_KIND: "a Stage-III policy"}.get(
            kind, "not a CHIP checkpoint" if kind is None else f"a {kind!r} file"
        )
        raise UsageError(
            f"checkpoint {path} is {what} (kind {kind!r}); inspect_skills reads a Stage-II checkpoint "
            f"(kind '{CHECKPOINT_KIND}': runs/stage2/<stamp>/model_N.pt from train.py stage=2)"
        )
    return load_checkpoint(path, CHECKPOINT_KIND)


def prepare_out_dir(out_dir: Path) -> None:
    """Refuse an ``out_dir`` holding anything but a previous inspection; clear that one's figures."""
    from chip.eval.skills import REPORT_KIND
    from chip.utils.checkpoint import check_writable_dir, refuse_to_replace

    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"out_dir {out_dir} is a file; pass a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not (out_dir / REPORT).is_file():
            raise UsageError(
                f"out_dir {out_dir} exists and holds files that are not an inspect_skills output (no "
                f"{REPORT}); pass another out_dir or empty it"
            )
        refuse_to_replace(out_dir / REPORT, REPORT_KIND, "skills report")
        for name in FIGURES:
            (out_dir / name).unlink(missing_ok=True)
    check_writable_dir(out_dir, "out_dir")


def training_history(ckpt_path: Path) -> tuple[dict | None, str, list[dict]]:
    """(TensorBoard history of the codebook tags or None, a note saying where it came from or why it is missing,
    the EMA usage of every model_*.pt beside the checkpoint)."""
    import torch
    from tqdm import tqdm

    from chip.eval.skills import HISTORY_TAGS, ema_usage, tensorboard_history

    run_dir = ckpt_path.resolve().parent
    history = tensorboard_history(run_dir)
    if history is None:
        note = (
            f"not available: no TensorBoard events with {list(HISTORY_TAGS)} in {run_dir} (the checkpoints "
            "beside it, if any, still give the EMA counts of each saved iteration)"
        )
    else:
        note = (
            f"from the TensorBoard events in {run_dir}: per iteration, the mean over its mini-batches of each "
            "mini-batch's code perplexity and distinct codes (training mode, before the EMA update); "
            "Stage2/active_codes is K after every update by construction (see chip.eval.skills.ema_usage)"
        )
    rows = []
    files = sorted(run_dir.glob("model_*.pt"), key=lambda p: int(p.stem[6:]) if p.stem[6:].isdigit() else -1)
    for p in tqdm(files, desc="checkpoints beside it", unit="ckpt", disable=len(files) < 2):
        try:  # read lazily; only the quantizer's buffers (the inspected checkpoint itself is fully verified)
            c = torch.load(p, map_location="cpu", weights_only=True, mmap=True)
            q = c["student_state_dict"]
            rows.append(
                {
                    "iteration": int(c["iteration"]),
                    "file": p.name,
                    **ema_usage(q["quantizer.ema_count"], float(c["student_config"]["vq"]["dead_threshold"])),
                }
            )
        except Exception as e:  # noqa: BLE001 - a foreign or partial file beside the checkpoint: noted, skipped
            print(f"[inspect_skills] skipped {p.name} ({type(e).__name__})")
    for r in rows:
        r.pop("restarted_codes")
    return history, note, rows


def collect(ckpt: dict, models, args: dict) -> tuple[dict, dict]:
    """Samples of the student's (and prior's) tokens on the checkpoint's corpus (``chip.eval.skills.collect_codes``)
    and a description of the rollout."""
    import torch
    from tqdm import tqdm

    from chip.envs.tracking.env import TrackingEnv
    from chip.eval.skills import collect_codes, round_robin
    from chip.policies.skill import student_input
    from chip.stages.stage2 import check_obs_layout, env_config, load_mixed_library

    student, prior, bps, schema = models
    saved, teachers = ckpt["config"], tuple(ckpt["teachers"])
    corpus = args["corpus"] or saved["corpus"]
    lib = load_mixed_library(corpus, teachers, "cpu")
    order = round_robin(lib.clip_category)
    clip_ids = order[: args["clips"]] if args["clips"] else order
    env_cfg = env_config(saved["env"])
    env_cfg.sim_backend, env_cfg.cuda_graph = "mujoco", False
    env_cfg.episode_length_s = float(args["steps"])  # ≥ 1 s per step: never a time-out within the rollout
    env = TrackingEnv(
        env_cfg,
        lib,
        num_envs=min(args["num_envs"], clip_ids.numel()),
        device="cpu",
        seed=args["seed"],
        context=(schema, bps, saved["human_goal_horizon_s"]),
        history=prior.cfg.history,
    )
    check_obs_layout(ckpt["obs_schema"], env.obs_schema, args["checkpoint"], "inspect it with its own env settings")
    torch.manual_seed(args["seed"])
    waves = math.ceil(clip_ids.numel() / env.num_envs)
    with tqdm(total=waves * args["steps"], desc=f"student on {clip_ids.numel()} clips", unit="step") as bar:
        samples = collect_codes(
            env, student, prior if args["prior"] else None, student_input, clip_ids, args["steps"], bar.update
        )
    info = {
        "policy": "the reference-conditioned student (its tokens q = Q(E(o^E)) on the states it visits)",
        "prior_tokens": "argmax of the prior's logits given every context modality present" if args["prior"] else None,
        "corpus": str(corpus),
        "teachers": list(teachers),
        "num_clips": int(clip_ids.numel()),
        "clips": [lib.clip_names[int(i)] for i in clip_ids],
        "steps_per_clip": args["steps"],
        "dt_s": env.dt,
        "samples_per_clip": {lib.clip_names[int(c)]: int((samples["clip"] == c).sum()) for c in clip_ids},
        "num_envs": env.num_envs,
        "samples": int(samples["codes"].numel()),
        "sim_backend": type(env.sim).__name__,
    }
    return samples, info


# ------------------------------------------------------------------------------------------- tokens from the stand
def pick_gl() -> str | None:
    """MUJOCO_GL as set, else the first of egl / osmesa that opens an offscreen renderer (probed in a subprocess;
    mujoco reads the choice when it is imported, so this runs first); None when neither does."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    probe = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8)"
    for gl in ("egl", "osmesa"):
        ok = (
            subprocess.run(
                [sys.executable, "-c", probe], env={**os.environ, "MUJOCO_GL": gl}, capture_output=True, timeout=60
            ).returncode
            == 0
        )
        if ok:
            os.environ["MUJOCO_GL"] = gl
            return gl
    return None


def decode_tokens(ckpt: dict, student, tokens: list[int], args: dict, out_dir: Path, gl_note: str) -> dict:
    """Each token decoded from the stand keyframe (``chip.eval.skills.decode_from_stand``): per-token motion
    numbers, the skeleton figure and, with offscreen GL, the rendered contact sheet."""
    import torch
    from tqdm import tqdm

    from chip.envs.stand import stand_env
    from chip.eval import skills

    env = stand_env(ckpt["config"].get("env", {}), len(tokens), args["decode_s"], args["seed"])
    steps = max(1, round(args["decode_s"] / env.dt))
    frame_steps = sorted({round(i * steps / (args["frames"] - 1)) for i in range(args["frames"])})
    recorder, frames, render_note = None, [[] for _ in tokens], gl_note
    if args["render"] != "false" and gl_note.startswith("MUJOCO_GL="):
        from chip.eval.video import VideoRecorder

        recorder = VideoRecorder(env.sim, 0, 240, 240)
        if not recorder.ok:
            recorder, render_note = None, recorder.reason

    def capture(step: int) -> None:
        if recorder is not None and step in frame_steps:
            for i in range(len(tokens)):
                recorder.env_id = i
                recorder.capture()
                frames[i].append(recorder.frames.pop())

    with tqdm(total=steps, desc=f"decoding {len(tokens)} tokens from the stand", unit="step") as bar:
        rollout = skills.decode_from_stand(env, student, torch.tensor(tokens), steps, capture, bar.update)
    motions = skills.token_motion(rollout, env.dt)
    figures = {
        "token_rollouts": str(
            skills.plot_token_rollouts(
                rollout["body_pos"],
                skills.skeleton_parents(env.sim.world),
                tokens,
                motions,
                frame_steps,
                env.dt,
                out_dir / "token_rollouts.png",
            )
        )
    }
    if recorder is not None:
        figures["token_contact_sheet"] = str(
            skills.plot_contact_sheet(
                frames, tokens, [s * env.dt for s in frame_steps], out_dir / "token_contact_sheet.png"
            )
        )
    return {
        "duration_s": steps * env.dt,
        "frame_times_s": [s * env.dt for s in frame_steps],
        "start": "G1 stand keyframe at rest (chip.robot.g1.DEFAULT_JOINT_POS, pelvis at STAND_ROOT_POS)",
        "rendered": recorder is not None,
        "render_note": None if recorder is not None else render_note,
        "tokens": [{"token": t, **m} for t, m in zip(tokens, motions)],
        "figures": figures,
    }


# ------------------------------------------------------------------------------------------- report
def build_report(path: Path, ckpt: dict, models, args: dict, out_dir: Path) -> dict:
    from chip.eval import skills
    from chip.motion.categories import CATEGORIES

    student, prior, _, schema = models
    vq = student.quantizer.cfg
    k = vq.n_codes
    bad = [t for t in args["tokens"] if not 0 <= t < k]
    if bad:
        raise UsageError(f"field 'tokens': codes {bad} outside [0, {k}) of this codebook")
    history, history_note, per_ckpt = training_history(path)
    samples, rollout = collect(ckpt, models, args)
    counts = {"student": skills.code_counts(samples["codes"], k)}
    if samples["prior_codes"] is not None:
        counts["prior"] = skills.code_counts(samples["prior_codes"], k)
    names = list(schema.names)
    by_cat = skills.histograms_by_group(samples["codes"], samples["category"], list(CATEGORIES), k)
    by_mod = skills.histograms_by_modality(samples["codes"], samples["avail"], names, k)
    figures = {
        "usage": str(skills.plot_usage(counts, out_dir / "usage.png")),
        "tokens_by_category": str(
            skills.plot_histograms(by_cat, "student tokens per motion category", out_dir / "tokens_by_category.png")
        ),
        "tokens_by_modality": str(
            skills.plot_histograms(
                by_mod, "student tokens per context modality present", out_dir / "tokens_by_modality.png"
            )
        ),
    }
    prior_by_mod = None
    if "prior" in counts:
        prior_by_mod = skills.histograms_by_modality(samples["prior_codes"], samples["avail"], names, k)
        figures["prior_tokens_by_modality"] = str(
            skills.plot_histograms(
                prior_by_mod,
                "prior argmax tokens per context modality present",
                out_dir / "prior_tokens_by_modality.png",
            )
        )
    if history is not None or per_ckpt:
        figures["training_history"] = str(skills.plot_history(history, per_ckpt, k, out_dir / "training_history.png"))
    tokens = args["tokens"] or [
        e["code"] for e in skills.usage_summary(counts["student"], args["num_tokens"])["top_codes"]
    ]
    gl = args.get("gl")
    gl_note = (
        f"MUJOCO_GL={gl}"
        if gl
        else (
            "render=false"
            if args["render"] == "false"
            else "no offscreen GL (MUJOCO_GL=egl and osmesa both failed to open a renderer)"
        )
    )
    decoded = decode_tokens(ckpt, student, tokens, args, out_dir, gl_note)
    figures.update(decoded.pop("figures"))
    share = counts["student"].double() / max(int(counts["student"].sum()), 1)
    for row in decoded["tokens"]:
        row["share"] = float(share[row["token"]])
    summarize = lambda groups: {n: skills.usage_summary(c, 5) for n, c in groups.items()}  # noqa: E731
    return {
        "kind": skills.REPORT_KIND,
        "schema_version": 1,
        "checkpoint": str(path),
        "iteration": ckpt["iteration"],
        "codebook": {"n_codes": k, "code_dim": vq.dim, "dead_threshold": vq.dead_threshold, "decay": vq.decay},
        "training_history": {
            "available": history is not None,
            "note": history_note,
            "tags": history or {},
            "checkpoints": per_ckpt,
        },
        "ema_usage": skills.ema_usage(student.quantizer.ema_count.cpu(), vq.dead_threshold),
        "rollout": rollout,
        "usage": {name: skills.usage_summary(c) for name, c in counts.items()},
        "by_category": summarize(by_cat),
        "by_modality": summarize(by_mod),
        "prior_by_modality": None if prior_by_mod is None else summarize(prior_by_mod),
        "decoded_tokens": decoded,
        "figures": figures,
    }


def summary(report: dict, out_dir: Path) -> str:
    """The one-screen summary printed at the end."""
    k, use, lines = report["codebook"]["n_codes"], report["usage"], []
    ro, hist = report["rollout"], report["training_history"]
    lines.append(f"[inspect_skills] {report['checkpoint']} (iteration {report['iteration']}), K = {k} codes")
    lines.append(
        f"  samples: {ro['samples']} ({ro['num_clips']} clips x {ro['steps_per_clip']} steps, student tracking)"
    )
    for name, u in use.items():
        lines.append(
            f"  {name:<8} codes used {u['codes_used']}/{k} ({100 * u['usage_fraction']:.0f} %), perplexity "
            f"{u['perplexity']:.1f}, dead {u['num_dead_codes']}, top {[e['code'] for e in u['top_codes'][:5]]}"
        )
    ema = report["ema_usage"]
    lines.append(
        f"  EMA counts at save: perplexity {ema['ema_perplexity']:.1f}, restarted at the last update "
        f"{ema['restarted_last_update']}"
    )
    if hist["available"]:
        p = hist["tags"].get("Stage2/perplexity")
        if p:
            lines.append(
                f"  over training (TensorBoard): batch perplexity {p['values'][0]:.1f} at it {p['steps'][0]} "
                f"→ {p['values'][-1]:.1f} at it {p['steps'][-1]} ({len(p['steps'])} iterations)"
            )
    else:
        lines.append(f"  over training: {hist['note']}")
    if hist["checkpoints"]:
        lines.append(
            f"  checkpoints beside it: {len(hist['checkpoints'])} (EMA perplexity per iteration in the report)"
        )
    cats = ", ".join(f"{n} {c['perplexity']:.1f}" for n, c in report["by_category"].items())
    mods = ", ".join(f"{n} {c['perplexity']:.1f}" for n, c in report["by_modality"].items())
    lines.append(f"  perplexity per category: {cats}")
    lines.append(f"  perplexity per modality present: {mods}")
    dec = report["decoded_tokens"]
    fell = [t["token"] for t in dec["tokens"] if t["fell"]]
    lines.append(
        f"  decoded {len(dec['tokens'])} tokens for {dec['duration_s']:.2f} s from the stand: fell {fell or 'none'}; "
        f"moved most: token {max(dec['tokens'], key=lambda t: t['displacement_xy_m'])['token']}"
    )
    if not dec["rendered"]:
        lines.append(f"  contact sheet not rendered: {dec['render_note']} (the skeleton figure is drawn anyway)")
    lines.append(f"  written to {out_dir}/: {REPORT}, " + ", ".join(Path(p).name for p in report["figures"].values()))
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    try:
        args = parse_args(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    args["gl"] = pick_gl() if args["render"] != "false" else None  # before anything imports mujoco
    if args["render"] == "true" and args["gl"] is None:
        print(
            "error: render=true but no offscreen GL opens (MUJOCO_GL=egl and osmesa both failed); install EGL or "
            "OSMesa, or pass render=auto",
            file=sys.stderr,
        )
        return 1
    from chip.eval.tracking import write_report
    from chip.stages.run_control import USER_ERRORS

    try:
        path = Path(args["checkpoint"])
        ckpt = load_stage2(path)
        out_dir = Path(args["out_dir"]) if args["out_dir"] else path.resolve().parent / f"skills_{path.stem}"
        prepare_out_dir(out_dir)
        from chip.policies.skill import load_stage2_models

        models = load_stage2_models(ckpt, "cpu")
        report = build_report(path, ckpt, models, args, out_dir)
        write_report(out_dir / REPORT, report)
    except (*USER_ERRORS, UsageError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(summary(report, out_dir))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main(sys.argv[1:]))
