"""Prior code accuracy per modality subset, on a tiny prior that learns tokens from the goal (CPU, seconds)."""

from __future__ import annotations

import torch

from chip.context.schema import ContextSchema
from chip.eval.prior import code_accuracy
from chip.models.prior import InteractionPrior, PriorConfig

SCHEMA = ContextSchema(names=("human_goal", "text"))


def test_accuracy_per_subset_follows_the_informative_modality():
    torch.manual_seed(0)
    prior = InteractionPrior(
        PriorConfig(4, 5, n_codes=8, d_model=32, n_layers=1, n_heads=2, d_ff=64, tokenizer_hidden=32, p_mask=0.0),
        SCHEMA,
    )
    n = 512
    codes = torch.randint(0, 8, (n,))
    ctx = {"human_goal": torch.nn.functional.one_hot(codes, 10).float(), "text": torch.randn(n, 384)}  # goal decides
    prop, avail = torch.randn(n, 5, 4), torch.ones(n, 2, dtype=torch.bool)
    opt = torch.optim.Adam(prior.parameters(), 3e-3)
    for _ in range(150):
        loss = prior.loss(prop, ctx, avail, codes)
        opt.zero_grad()
        loss.backward()
        opt.step()
    acc = code_accuracy(prior, prop, ctx, avail, codes, ks=(1, 5))
    assert acc["all/top1"] > 0.95 and acc["only_human_goal/top1"] > 0.95
    assert acc["none/top1"] < 0.4 and acc["only_text/top1"] < 0.4  # chance 1/8 (text is noise)
    assert acc["none/top5"] >= acc["none/top1"] and prior.training  # mode restored
