"""Stage-II prior evaluation: top-k accuracy of the prior's token prediction per modality subset (paper Sec. 4).

Subsets: ``all`` (every available modality), ``none`` (unconditional: the CFG baseline) and each single
modality ``only_<name>`` (where it is available). Targets are the student's tokens q = Q(E(o^E)).
"""

from __future__ import annotations

import torch


@torch.no_grad()
def code_accuracy(
    prior,
    prop_hist: torch.Tensor,
    ctx: dict[str, torch.Tensor],
    avail: torch.Tensor,
    codes: torch.Tensor,
    ks: tuple[int, ...] = (1, 5),
    batch: int = 4096,
) -> dict[str, float]:
    """{f"{subset}/top{k}": accuracy} over samples prop_hist (B, H, P), ctx, avail (B, M) bool, codes (B,).

    ``only_<m>`` is measured on the samples where m is available; subsets without samples are left out.
    """
    was_training = prior.training
    prior.eval()
    names = list(prior.schema.names)
    subsets = {"all": avail, "none": torch.zeros_like(avail)}
    for i, m in enumerate(names):
        keep = torch.zeros_like(avail)
        keep[:, i] = avail[:, i]
        subsets[f"only_{m}"] = keep
    out: dict[str, float] = {}
    for name, mask in subsets.items():
        rows = torch.arange(codes.shape[0], device=codes.device)
        if name.startswith("only_"):
            rows = rows[mask.any(-1)]
        if rows.numel() == 0:
            continue
        hits = {k: 0 for k in ks}
        for s in range(0, rows.numel(), batch):
            r = rows[s : s + batch]
            logits = prior(prop_hist[r], {k: v[r] for k, v in ctx.items()}, mask[r], drop=False)
            top = logits.topk(max(ks), -1).indices  # (b, kmax)
            for k in ks:
                hits[k] += int((top[:, :k] == codes[r, None]).any(-1).sum())
        for k in ks:
            out[f"{name}/top{k}"] = hits[k] / rows.numel()
    prior.train(was_training)
    return out
