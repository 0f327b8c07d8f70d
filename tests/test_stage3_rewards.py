"""Stage-III reward terms against hand computations (the pure functions, and the registered terms on a stand-in
command that has only the typed ``GoalCommand`` properties); Succ/Dist bookkeeping of finished rollouts."""

from __future__ import annotations

import math
from types import SimpleNamespace

import torch

from chip.envs.tasks import rewards as R
from chip.envs.tasks import terms as task_terms
from chip.envs.tasks.command import NAV, RELOC, EpisodeEnd
from chip.envs.tasks.config import navigation_rewards, relocation_rewards
from chip.envs.tasks.registry import task_class, task_config
from chip.envs.term_config import TermConfig
from chip.envs.terms import bind_rewards, bind_terminations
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
    imp = R.improvement(
        torch.tensor([2.0, 1.0, 0.2, 3.0]),
        torch.tensor([1.9, 1.5, 0.1, 0.5]),
        inside=torch.tensor([False, False, True, False]),
    )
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
    assert R.points_in_boxes(pts, **box, box_yaw=torch.tensor([[math.pi / 2]]), valid=~valid).tolist() == [
        [False, False]
    ]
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
    assert w(nav) == {
        "nav_pos": 4.0,
        "nav_improve": 2.0,
        "nav_still": 2.0,
        "nav_collision": -10.0,
        "nav_root_velocity": -10.0,
        "nav_success": 50.0,
        "nav_failure": -50.0,
        "action_rate": -0.01,
        "energy": -1e-4,
        "joint_limit": -0.1,
        "undesired_contacts": -0.1,
    }
    assert w(rel) == {
        "reloc_target": 4.0,
        "reloc_improve": 2.0,
        "reloc_success": 20.0,
        "reloc_failure": -10.0,
        "action_rate": -0.01,
        "energy": -1e-4,
        "joint_limit": -0.1,
        "undesired_contacts": -0.1,
    }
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
    rows = [
        {"success": True, "dist_m": 0.1, "coll": 0.0, "fell": False, "bad_world": False},
        {"success": False, "dist_m": 0.3, "coll": 0.5, "fell": True, "bad_world": False},
    ]
    out = summarize(rows)
    assert (
        out["succ_pct"] == 50.0 and abs(out["dist_m"] - 0.2) < 1e-9 and out["coll"] == 0.25 and out["fail_pct"] == 50.0
    )


def test_table_columns_come_from_the_task_config():
    summary = {"succ_pct": 50.0, "dist_m": 0.25, "coll": 0.125, "fail_pct": 10.0}
    nav = markdown_table(task_config("navigation"), summary, "X")
    assert nav.splitlines()[0] == "| Method | Scene Nav.: Succ. ↑ | Dist. ↓ | Coll. ↓ | Fail. ↓ |"
    assert nav.splitlines()[2] == "| X | 50.0 | 0.25 | 0.12 | 10.0 |"
    rel = markdown_table(task_config("relocation"), summary, "X")  # the paper's relocation column has no Coll.
    assert rel.splitlines()[0] == "| Method | Object Reloc.: Succ. ↑ | Dist. ↓ | Fail. ↓ |"
    assert rel.splitlines()[2] == "| X | 50.0 | 0.25 | 10.0 |"


def goal_env() -> SimpleNamespace:
    """3 envs: a stand-in command with the ``GoalCommand`` properties only (no ``metrics``: a term reading the
    dict fails) and a stand-in sim. Env 0 navigates inside its region (and switches to phase 1 this step), env 1
    relocates and fell, env 2 navigates
    outside its region, fell, moves fast and pushes furniture."""
    n, j, lb = 3, 29, 30
    cmd = SimpleNamespace(
        uses_objects=True,
        step_phase=torch.tensor([NAV, RELOC, NAV]),
        phase=torch.tensor([RELOC, RELOC, NAV]),
        nav_distance=torch.tensor([0.1, 1.0, 1.15]),
        nav_distance_prev=torch.tensor([0.3, 1.0, 1.0]),
        in_nav_region=torch.tensor([True, False, False]),
        nav_radius=torch.full((n,), 0.15),
        object_distance=torch.tensor([0.5, 0.2, 0.0]),
        object_distance_prev=torch.tensor([0.5, 0.7, 0.0]),
        nav_success=torch.tensor([True, False, False]),
        reloc_success=torch.tensor([False, True, False]),
        fallen=torch.tensor([False, True, True]),
        scene_force=torch.zeros(n, lb),
        box_pos=torch.tensor([[[0.0, 0.0, 0.5]]]).repeat(n, 1, 1),
        box_half=torch.full((n, 1, 3), 0.5),
        box_yaw=torch.zeros(n, 1),
        box_valid=torch.tensor([[True], [False], [False]]),
        object_index=torch.zeros(n, dtype=torch.long),
        kp=torch.full((j,), 10.0),
        kd=torch.ones(j),
        effort=torch.full((j,), 5.0),
    )
    cmd.scene_force[1:, 3] = 2.0  # body 3 (undesired) pushes furniture in envs 1 and 2
    sim = SimpleNamespace(
        root_lin_vel_w=torch.tensor([[0.3, 0.4, 0.0], [3.0, 0.0, 0.0], [3.0, 0.0, 0.0]]),
        joint_pos=torch.zeros(n, j),
        joint_vel=torch.zeros(n, j),
        ctrl=torch.zeros(n, j),
        body_pos_w=torch.full((n, lb, 3), 50.0),
    )
    sim.joint_pos[0, 0] = 0.5
    sim.ctrl[0, 0], sim.joint_vel[0, 0] = 0.2, 0.5
    sim.body_pos_w[:, 5] = torch.tensor([0.1, 0.1, 0.5])  # inside env 0's box (the only valid one)
    undesired = torch.zeros(lb, dtype=torch.bool)
    undesired[3] = True
    return SimpleNamespace(command=cmd, sim=sim, default_joint_pos=torch.zeros(j), undesired_contact_bodies=undesired)


def test_task_terms_read_the_typed_command_properties():
    env = goal_env()
    rewards = bind_rewards({**navigation_rewards(), **relocation_rewards(), "energy": TermConfig(task_terms.energy)})
    got = {t.name: t(env) for t in rewards}
    e = math.exp
    expected = {
        "nav_pos": [1.0, 0.0, e(-2.0)],  # gated to phase 0; exp(−max(d − 0.15, 0)/0.5)
        "nav_improve": [0.0, 0.0, -0.15],  # zero inside the region
        "nav_still": [e(-0.5 / 0.25) * e(-0.25), 0.0, 0.0],  # only where d < radius: ‖v_xy‖ 0.5, ‖q − q0‖² 0.25
        "nav_collision": [1.0, 0.0, 1.0],  # env 0 intersects its box, env 2 pushes with an undesired body
        "nav_root_velocity": [0.0, 0.0, 1.0],  # 3 m/s > 2 m/s in phase 0 only
        "nav_success": [1.0, 0.0, 0.0],
        "nav_failure": [0.0, 0.0, 1.0],
        "reloc_target": [0.0, e(-0.2 / 0.5), 0.0],
        "reloc_improve": [0.0, 0.5, 0.0],
        "reloc_success": [0.0, 1.0, 0.0],
        "reloc_failure": [0.0, 1.0, 0.0],
        "energy": [abs((10 * (0.2 - 0.5) - 1 * 0.5) * 0.5), 0.0, 0.0],  # |τ q̇|, τ = k_p (q* − q) − k_d q̇
    }
    assert set(got) == set(expected)
    for name, want in expected.items():
        assert torch.allclose(got[name], torch.tensor(want), atol=1e-6), (name, got[name])
    terms = {
        t.name: t(env)
        for t in bind_terminations(
            {"fall": TermConfig(task_terms.fall), "reloc_done": TermConfig(task_terms.reloc_done)}
        )
    }
    assert terms["fall"].tolist() == [False, True, True] and terms["reloc_done"].tolist() == [False, True, False]
