"""The MaskedMimic-style mask sampler (chip.baselines.masks) and the zero-shot task constraints
(chip.baselines.maskedmimic): every pattern at its configured frequency, kept slots thinned at ``keep_prob``, an
unavailable slot never visible; a navigation goal becomes one root constraint, a relocation goal the object one.
Tolerances: 5 binomial standard deviations (a false failure about once in 3.5 million runs)."""

from __future__ import annotations

import math

import pytest
import torch

from chip.baselines.masks import MaskPattern, default_patterns, pattern_table, sample_masks, slot_groups

F, N = 4, 40_000


def tolerance(p: float, n: int) -> float:
    return 5.0 * math.sqrt(p * (1.0 - p) / n)


def test_every_pattern_at_its_configured_frequency():
    patterns = default_patterns()
    probs, keep, keep_prob = pattern_table(patterns, F)
    gen = torch.Generator().manual_seed(0)
    ids, visible = sample_masks(N, probs, keep, keep_prob, torch.ones(N, 2 * F + 3, dtype=torch.bool), gen)
    total = sum(p.weight for p in patterns.values())
    groups = slot_groups(F)
    for i, (name, pat) in enumerate(patterns.items()):
        p = pat.weight / total
        freq = float((ids == i).float().mean())
        assert abs(freq - p) <= tolerance(p, N), (name, freq, p)
        rows = visible[ids == i]  # (n_i, S)
        for s, g in enumerate(groups):
            rate = float(rows[:, s].float().mean())
            want = pat.keep_prob if g in pat.keep else 0.0
            assert abs(rate - want) <= tolerance(want, rows.shape[0]) + 1e-9, (name, s, g, rate, want)


def test_unavailable_slots_stay_masked_and_weights_normalise():
    probs, keep, keep_prob = pattern_table({"a": MaskPattern(3.0), "b": MaskPattern(1.0, ["root"])}, F)
    assert torch.allclose(probs, torch.tensor([0.75, 0.25]))
    avail = torch.ones(N, 2 * F + 3, dtype=torch.bool)
    avail[:, 2 * F] = False  # no object target
    avail[: N // 2, 2 * F + 1] = False  # half without a scene
    _, visible = sample_masks(N, probs, keep, keep_prob, avail, torch.Generator().manual_seed(1))
    assert not bool((visible & ~avail).any())


def test_bad_patterns_are_refused():
    with pytest.raises(ValueError, match="unknown groups"):
        pattern_table({"x": MaskPattern(1.0, ["feet"])}, F)
    with pytest.raises(ValueError, match="positive sum"):
        pattern_table({"x": MaskPattern(0.0)}, F)


def test_task_goal_becomes_a_sparse_future_constraint():
    from chip.baselines.maskedmimic import env_schema, task_constraints

    schema = env_schema(text=False)
    n = 3
    ctx = {m: torch.zeros(n, *schema.shape(m)) for m in schema.names}
    avail = torch.zeros(n, len(schema.names), dtype=torch.bool)
    hg, og, h = schema.index("human_goal"), schema.index("object_goal"), schema.index("height")
    ctx["human_goal"][:, :2] = torch.tensor([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]])
    avail[:2, hg] = True  # envs 0, 1 navigate; env 2 relocates
    avail[2, og] = True
    avail[:, h] = True
    root, body, visible = task_constraints(ctx, avail, schema, F, horizon_s=2.0, max_speed=1.0)
    assert torch.allclose(root[0, -1], torch.tensor([1.2, 1.6, 0.0]), atol=1e-5)  # 5 m clipped to 1 m/s × 2 s
    assert torch.allclose(root[1, -1], torch.tensor([0.3, 0.4, 0.0]), atol=1e-5)  # within reach: as it is
    assert root[:, :-1].abs().sum() == 0 and body.abs().sum() == 0
    want = torch.zeros(n, 2 * F + 3, dtype=torch.bool)
    want[:2, F - 1] = True  # the root at the last future time only
    want[2, 2 * F] = True  # the object target
    want[:, 2 * F + 1] = True  # the heightmap
    assert torch.equal(visible, want)


def test_baselines_sit_beside_the_stages():
    """chip/baselines imports neither the pipeline nor the exporters, and no layer below the stages imports it
    (the check of tests/test_layering.py, for the new package)."""
    from test_layering import CHIP, chip_imports

    own = {p.name: chip_imports(p) & {"pipeline", "export"} for p in (CHIP / "baselines").glob("*.py")}
    assert not any(own.values()), own
    lower = ("utils", "robot", "assets", "sim", "motion", "context", "models", "policies", "algorithms", "envs", "eval")
    users = [str(p) for pkg in lower for p in (CHIP / pkg).rglob("*.py") if "baselines" in chip_imports(p)]
    assert not users, users
