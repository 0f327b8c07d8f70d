"""Stage-III reward terms against hand computations; Succ/Dist bookkeeping of finished rollouts (pure torch)."""

from __future__ import annotations

import math

import torch

from chip.envs.tasks import rewards as R
from chip.envs.tasks.command import EpisodeEnd
from chip.envs.tasks.registry import task_class, task_config
from chip.eval.tasks import markdown_table, summarize


def task_rewards(task: str) -> dict:
    return task_config(task).rewards


def task_terminations(task: str) -> dict:
    return task_config(task).terminations


def episode_outcome(task: str, reached, d_nav, d_obj_xy, fell, radius):
    """The registered task's own success metric (``TaskCommand.outcome`` needs no env)."""
    cmd = task_class(task).__new__(task_class(task))
    return cmd.outcome(EpisodeEnd(reached, d_nav, d_obj_xy, fell, radius))


def test_navigation_position_improvement_and_stillness():
    d = torch.tensor([0.1, 0.15, 1.15])
    assert torch.allclose(R.nav_position(d, 0.15), torch.tensor([1.0, 1.0, math.exp(-2.0)]))
    imp = R.improvement(torch.tensor([2.0, 1.0, 0.2, 3.0]), torch.tensor([1.9, 1.5, 0.1, 0.5]),
                        inside=torch.tensor([False, False, True, False]))  # fmt: skip
    assert torch.allclose(imp, torch.tensor([0.1, -0.5, 0.0, 1.0]))  # clipped to 1, zero inside the region
    q0 = torch.zeros(3, 29)
    q = q0.clone()
    q[1, 0] = 0.5
    v = torch.tensor([[0.0, 0.0], [0.3, 0.4], [0.0, 0.0]])
    still = R.stillness(torch.tensor([0.1, 0.1, 0.2]), 0.15, v, q, q0[0], sigma_v=0.25, sigma_q=1.0)
    assert torch.allclose(still, torch.tensor([1.0, math.exp(-0.5 / 0.25) * math.exp(-0.25), 0.0]))


def test_collision_velocity_energy_and_relocation_terms():
    # a 1.0 × 0.2 box at (1, 0, 0.5): (1.05, 0.45, 0.5) lies inside it only when it is turned by 90°
    pts = torch.tensor([[[1.05, 0.45, 0.5], [0.0, 0.0, 0.5]]])  # (N=1, L=2, 3)
    box = dict(box_pos=torch.tensor([[[1.0, 0.0, 0.5]]]), box_half=torch.tensor([[[0.5, 0.1, 0.5]]]))
    valid = torch.tensor([[True]])
    assert R.points_in_boxes(pts, **box, box_yaw=torch.tensor([[0.0]]), valid=valid).tolist() == [[False, False]]
    assert R.points_in_boxes(pts, **box, box_yaw=torch.tensor([[math.pi / 2]]), valid=valid).tolist() == [[True, False]]
    assert R.points_in_boxes(pts, **box, box_yaw=torch.tensor([[math.pi / 2]]), valid=~valid).tolist() == [[False, False]]
    force = torch.tensor([[2.0, 0.0], [0.5, 0.0], [0.0, 3.0]])  # (N, L=2)
    undesired = torch.tensor([True, False])
    hit = torch.tensor([[False, False], [False, True], [False, False]])
    assert R.scene_collision(force, undesired, hit).tolist() == [1.0, 1.0, 0.0]  # body 1 is allowed to touch
    assert R.excessive_velocity(torch.tensor([[1.0, 1.0, 1.0], [0.5, 0.0, 0.0]]), 1.5).tolist() == [1.0, 0.0]
    tau, qd = torch.tensor([[2.0, -3.0]]), torch.tensor([[0.5, 1.0]])
    assert torch.allclose(R.energy(tau, qd), torch.tensor([4.0]))  # |1| + |-3|
    kp, kd, lim = torch.tensor([10.0, 10.0]), torch.tensor([1.0, 1.0]), torch.tensor([5.0, 5.0])
    tau = R.pd_torque(torch.tensor([[0.2, 1.0]]), torch.zeros(1, 2), torch.tensor([[1.0, 0.0]]), kp, kd, lim)
    assert torch.allclose(tau, torch.tensor([[1.0, 5.0]]))  # 10·0.2 − 1·1; 10·1 clipped to 5
    assert torch.allclose(R.object_target(torch.tensor([0.0, 0.5])), torch.tensor([1.0, math.exp(-1.0)]))


def test_task_weights_are_the_papers():
    nav, rel = task_rewards("navigation"), task_rewards("relocation")
    w = lambda r: {k: v.weight for k, v in r.items()}  # noqa: E731
    assert w(nav) == {"nav_pos": 4.0, "nav_improve": 2.0, "nav_still": 2.0, "nav_collision": -10.0,
                      "nav_root_velocity": -10.0, "nav_success": 50.0, "nav_failure": -50.0, "action_rate": -0.01,
                      "energy": -1e-4, "joint_limit": -0.1, "undesired_contacts": -0.1}  # fmt: skip
    assert w(rel) == {"reloc_target": 4.0, "reloc_improve": 2.0, "reloc_success": 20.0, "reloc_failure": -10.0,
                      "action_rate": -0.01, "energy": -1e-4, "joint_limit": -0.1, "undesired_contacts": -0.1}  # fmt: skip
    assert set(task_rewards("compositional")) == set(nav) | set(rel)
    assert "reloc_done" not in task_terminations("navigation") and "reloc_done" in task_terminations("compositional")


def test_episode_outcome_bookkeeping():
    reached = torch.tensor([True, True, False, True])
    d_nav = torch.tensor([0.05, 0.5, 2.0, 0.1])
    d_obj = torch.tensor([0.1, 0.1, 0.1, 0.3])
    fell = torch.tensor([False, False, False, True])
    s, d = episode_outcome("navigation", reached, d_nav, d_obj, fell, 0.15)
    assert s.tolist() == [True, True, False, False] and torch.equal(d, d_nav)  # reached, no fall; Dist = final
    s, d = episode_outcome("relocation", reached, d_nav, d_obj, fell, 0.15)
    assert s.tolist() == [True, True, True, False] and torch.equal(d, d_obj)
    s, _ = episode_outcome("compositional", reached, d_nav, d_obj, fell, 0.15)
    assert s.tolist() == [True, True, False, False]  # both phases needed
    rows = [{"success": True, "dist_m": 0.1, "coll": 0.0, "fell": False, "bad_world": False},
            {"success": False, "dist_m": 0.3, "coll": 0.5, "fell": True, "bad_world": False}]  # fmt: skip
    out = summarize(rows)
    assert out["succ_pct"] == 50.0 and abs(out["dist_m"] - 0.2) < 1e-9 and out["coll"] == 0.25 and out["fail_pct"] == 50.0


def test_table_columns_come_from_the_task_config():
    summary = {"succ_pct": 50.0, "dist_m": 0.25, "coll": 0.125, "fail_pct": 10.0}
    nav = markdown_table(task_config("navigation"), summary, "X")
    assert nav.splitlines()[0] == "| Method | Scene Nav.: Succ. ↑ | Dist. ↓ | Coll. ↓ | Fail. ↓ |"
    assert nav.splitlines()[2] == "| X | 50.0 | 0.25 | 0.12 | 10.0 |"
    rel = markdown_table(task_config("relocation"), summary, "X")  # the paper's relocation column has no Coll.
    assert rel.splitlines()[0] == "| Method | Object Reloc.: Succ. ↑ | Dist. ↓ | Fail. ↓ |"
    assert rel.splitlines()[2] == "| X | 50.0 | 0.25 | 10.0 |"
