#!/usr/bin/env python
"""What storing the Stage-II models in bfloat16 costs (issue 28 §4), measured on the CPU.

Builds the student (o^E 357, s^prop 96) and the prior at the paper's default sizes (``StudentConfig`` /
``PriorConfig``), trains them a few AdamW steps on synthetic data (per-dimension offsets and scales, so the input
normalisers hold non-trivial statistics; teacher actions a fixed function of o^E; the prior fits the student's
tokens, which its s^prop history determines), then compares, on a fixed random batch and in float32 arithmetic,
the models as trained with the same models after a bfloat16 round trip of their stored weights
(``chip.pipeline.parts.to_bfloat16`` → ``to_float32``): the prior's logits (max / mean abs difference, top-1
agreement), the decoded actions of the same tokens, and the file sizes. Two variants: the default (the input
normalisers' statistics kept float32) and every floating tensor in bfloat16. Writes JSON.

    python scripts/measure_bf16_storage.py --out docs/benchmarks/bf16_storage.json
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from chip.context.schema import ContextSchema  # noqa: E402
from chip.models.prior import InteractionPrior, PriorConfig  # noqa: E402
from chip.models.student import StudentConfig, VQStudent  # noqa: E402
from chip.pipeline import parts  # noqa: E402
from chip.utils.checkpoint import save_checkpoint  # noqa: E402

OBS_DIM, PROP_DIM = 357, 96  # o^E = proprio 96 + reference 239 + one object slot 22 (docs/stage2.md)


def commit() -> str:
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class Data:
    """Synthetic o^E with per-dimension offsets and scales; s^prop = its first 96 dims (+ a drifting history)."""

    def __init__(self, schema: ContextSchema, history: int, seed: int) -> None:
        g = torch.Generator().manual_seed(seed)
        self.g, self.schema, self.history = g, schema, history
        self.offset = 0.5 * torch.randn(OBS_DIM, generator=g)
        self.scale = torch.exp(torch.empty(OBS_DIM).uniform_(-4.6, 0.0, generator=g))  # 0.01 .. 1
        self.teacher = torch.randn(OBS_DIM, 29, generator=g) / OBS_DIM**0.5

    def batch(self, b: int) -> dict:
        g = self.g
        z = torch.randn(b, OBS_DIM, generator=g)
        obs = self.offset + self.scale * z
        prop = obs[:, :PROP_DIM]
        drift = 0.1 * self.scale[:PROP_DIM] * torch.randn(b, self.history, PROP_DIM, generator=g)
        hist = prop.unsqueeze(1) + drift.flip(1).cumsum(1).flip(1) - drift[:, -1:]  # last frame = s_t
        ctx = {n: torch.randn(b, *self.schema.shape(n), generator=g) for n in self.schema.names}
        avail = torch.rand(b, len(self.schema.names), generator=g) < 0.7
        return {
            "obs": obs,
            "prop": prop,
            "hist": hist,
            "ctx": ctx,
            "avail": avail,
            "action": torch.tanh(z @ self.teacher),
        }


def train(student: VQStudent, prior: InteractionPrior, data: Data, steps: int, batch: int) -> dict:
    opt = torch.optim.AdamW([*student.parameters(), *prior.parameters()], lr=2e-4)
    student.train(), prior.train()
    first = last = None
    for _ in range(steps):
        d = data.batch(batch)
        l_vq, stats = student.loss(d["obs"], d["prop"], d["action"])
        codes = student.codes(d["obs"])
        l_prior = prior.loss(d["hist"], d["ctx"], d["avail"], codes)
        opt.zero_grad(set_to_none=True)
        (l_vq + l_prior).backward()
        torch.nn.utils.clip_grad_norm_([*student.parameters(), *prior.parameters()], 1.0)
        opt.step()
        last = {"bc": float(stats["bc"]), "prior_ce": float(l_prior.detach()), "codes_used": int(stats["codes_used"])}
        first = first or last
    return {"first": first, "last": last}


def round_trip(model: torch.nn.Module, keep: tuple[str, ...]) -> torch.nn.Module:
    """A copy of ``model`` whose weights went through bfloat16 storage (float32 again after loading)."""
    import copy

    twin = copy.deepcopy(model)
    twin.load_state_dict(parts.to_float32(parts.to_bfloat16(model.state_dict(), keep)))
    return twin.eval()


@torch.no_grad()
def compare(student, prior, d: dict, keep: tuple[str, ...]) -> dict:
    s2, p2 = round_trip(student, keep), round_trip(prior, keep)
    logits, logits2 = prior(d["hist"], d["ctx"], d["avail"]), p2(d["hist"], d["ctx"], d["avail"])
    diff = (logits - logits2).abs()
    top2 = logits.topk(2, -1).values
    tokens = logits.argmax(-1)
    agree, margin = logits2.argmax(-1) == tokens, top2[:, 0] - top2[:, 1]  # float32 top-1 minus top-2 logit
    act, act2 = student.decode(d["prop"], tokens), s2.decode(d["prop"], tokens)
    rand_tok = torch.randint(student.cfg.vq.n_codes, tokens.shape, generator=torch.Generator().manual_seed(1))
    act_r, act_r2 = student.decode(d["prop"], rand_tok), s2.decode(d["prop"], rand_tok)
    tv = {}
    for t in (1.0, 0.05):  # total variation of the sampling distributions (Stage III samples at T = 0.05)
        tv[f"T{t}"] = float(0.5 * (torch.softmax(logits / t, -1) - torch.softmax(logits2 / t, -1)).abs().sum(-1).mean())
    codes, codes2 = student.codes(d["obs"]), s2.codes(d["obs"])
    return {
        "logits_max_abs_diff": float(diff.max()),
        "logits_mean_abs_diff": float(diff.mean()),
        "logits_std": float(logits.std()),
        "top1_top2_margin_median": float(margin.median()),
        "top1_agreement": float(agree.float().mean()),
        "top1_disagreement_max_margin": float(margin[~agree].max()) if bool((~agree).any()) else 0.0,
        "mean_total_variation": tv,
        "decoded_action_max_abs_diff_prior_tokens": float((act - act2).abs().max()),
        "decoded_action_mean_abs_diff_prior_tokens": float((act - act2).abs().mean()),
        "decoded_action_max_abs_diff_random_tokens": float((act_r - act_r2).abs().max()),
        "decoded_action_abs_mean": float(act.abs().mean()),
        "student_code_agreement_encoder": float((codes == codes2).float().mean()),
    }


def nbytes(obj) -> int:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getbuffer().nbytes


def sizes(student, prior, schema) -> dict:
    """File sizes: the Stage-II checkpoint without optimizer (as ``save_stage2_bf16`` writes it) and the part
    Stage III needs (prior, decoder, codebook), float32 vs bfloat16."""
    ckpt = {
        "kind": parts.STAGE2_KIND,
        "iteration": 0,
        "config": {},
        "student_state_dict": student.state_dict(),
        "prior_state_dict": prior.state_dict(),
        "context_schema": schema.to_dict(),
        "student_config": student.cfg.to_dict(),
        "prior_config": prior.cfg.to_dict(),
    }
    stage3 = {
        "prior": prior.state_dict(),
        "decoder": student.decoder.state_dict(),
        "codebook": student.quantizer.state_dict(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        f32 = save_checkpoint(
            Path(tmp) / "f32.pt",
            {k: v for k, v in ckpt.items() if k not in parts.DROPPED_FIELDS},
            {},
            parts.STAGE2_KIND,
            0,
        )
        bf16 = parts.save_stage2_bf16(ckpt, Path(tmp) / "bf16.pt")
        n32, n16 = f32.stat().st_size, bf16.stat().st_size
        loaded = parts.load_stage2_bf16(bf16)
        assert loaded["prior_state_dict"]["head.1.weight"].dtype == torch.float32
        n_parts = len(parts.parts_of(parts.split(bf16, Path(tmp) / "parts")))
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    return {
        "parameters": {"student": count(student), "decoder": count(student.decoder), "prior": count(prior)},
        "stage2_checkpoint_bytes": {"float32": n32, "bfloat16": n16},
        "stage3_part_bytes": {
            "float32": nbytes(stage3),
            "bfloat16": nbytes({k: parts.to_bfloat16(v) for k, v in stage3.items()}),
        },
        "bfloat16_checkpoint_parts_of_15MiB": n_parts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "docs/benchmarks/bf16_storage.json"))
    ap.add_argument("--steps", type=int, default=150, help="AdamW steps on synthetic data before measuring")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--eval-batch", type=int, default=2048)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    schema = ContextSchema()
    student_cfg = StudentConfig().with_dims(OBS_DIM, PROP_DIM)
    prior_cfg = PriorConfig().with_dims(PROP_DIM, student_cfg.n_codes)
    student, prior = VQStudent(student_cfg), InteractionPrior(prior_cfg, schema)
    data = Data(schema, prior_cfg.history, args.seed)
    t0 = time.time()
    losses = train(student, prior, data, args.steps, args.batch) if args.steps else None
    student.eval(), prior.eval()
    d = data.batch(args.eval_batch)
    out = {
        "what": "bfloat16 storage of the Stage-II weights (loaded back as float32, float32 arithmetic)",
        "device": f"cpu ({cpu_name()}, {torch.get_num_threads()} threads)",
        "torch": torch.__version__,
        "commit": commit(),
        "command": "python scripts/measure_bf16_storage.py " + " ".join(sys.argv[1:]),
        "models": {
            "obs_dim": OBS_DIM,
            "prop_dim": PROP_DIM,
            "student": student_cfg.to_dict(),
            "prior": prior_cfg.to_dict(),
            "context": list(schema.names),
        },
        "training": {
            "steps": args.steps,
            "batch": args.batch,
            "seed": args.seed,
            "losses": losses,
            "seconds": round(time.time() - t0, 1),
        },
        "eval_batch": args.eval_batch,
        "normalisers_float32": compare(student, prior, d, parts.KEEP_FLOAT32),
        "all_bfloat16": compare(student, prior, d, ()),
        "sizes": sizes(student, prior, schema),
    }
    for k in ("encoder_hidden", "decoder_hidden"):
        out["models"]["student"][k] = list(out["models"]["student"][k])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: out[k] for k in ("normalisers_float32", "all_bfloat16", "sizes")}, indent=2))


if __name__ == "__main__":
    main()
