"""Stage-III task command on constructed trajectories (a stand-in sim, no warp): the compositional state machine,
the relocation hold, fall and once-only success; goal sampling on the rooms' free floor; train/heldout split."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from chip.assets.scenes import SCENE_IDS_HELDOUT, SCENE_IDS_TRAIN, boxes_contain, get_scene
from chip.envs.tasks.command import NAV, RELOC, TaskCommand
from chip.envs.tasks.config import TaskEnvConfig, resolve
from chip.envs.tasks.goals import ScenePools, sample_point, split_scenes
from chip.envs.tasks.registry import task_class, task_config
from chip.robot import g1

ROOMS = ["room_000", "room_001"]


class StandInSim:
    """The attributes ``TaskCommand`` reads, as plain tensors the test writes."""

    def __init__(self, n: int, m: int):
        self.world = SimpleNamespace(
            num_scene_boxes=32, object_park_pose=lambda: np.tile([0, 0, 5, 1, 0, 0, 0.0], (m, 1))
        )
        self.root_pos = torch.zeros(n, 3)
        self.root_quat = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)
        self.object_pos_w, self.object_quat_w = torch.zeros(n, m, 3), torch.zeros(n, m, 4)
        self.contact_forces = torch.zeros(n, len(g1.BODY_NAMES), 4)
        self.body_pos_w = torch.full((n, len(g1.BODY_NAMES), 3), 50.0)  # far from all furniture

    def set_active_objects(self, ids, active):
        pass

    def set_scene(self, ids, *boxes):
        pass


def command(task: str, n: int = 3) -> tuple[TaskCommand, SimpleNamespace]:
    task_cfg = task_config(task)
    cfg = resolve(TaskEnvConfig(scenes=ROOMS, pool_points=256), task_cfg)
    cmd = task_class(task)(cfg, task_cfg)
    cmd.world_config(cfg, "cpu")
    env = SimpleNamespace(
        device="cpu",
        num_envs=n,
        generator=torch.Generator().manual_seed(0),
        dt=0.02,
        sim=StandInSim(n, len(cfg.objects)),
    )
    cmd.bind(env)
    state = cmd.resample(torch.arange(n))
    env.sim.root_pos[:] = state["root_pos"]
    if "object_pos" in state:
        env.sim.object_pos_w[:] = state["object_pos"]
    return cmd, env


def test_compositional_switches_once_when_the_base_reaches_the_object():
    cmd, env = command("compositional")
    obj = env.sim.object_pos_w[torch.arange(3), cmd.object_index]  # (3, 3)
    reach = cmd.nav_radius.clone()
    assert torch.allclose(reach, cmd.obj_radius[cmd.object_index] + cmd.task_cfg.reach_margin)
    # env 0 just inside its reach radius, env 1 just outside, env 2 where it started
    env.sim.root_pos[0, :2] = obj[0, :2] + torch.tensor([reach[0] - 0.01, 0.0])
    env.sim.root_pos[1, :2] = obj[1, :2] + torch.tensor([0.0, reach[1] + 0.01])
    cmd.compute_metrics(cmd.next_target())
    from chip.envs.commands import Command, GoalCommand

    assert isinstance(cmd, Command) and isinstance(cmd, GoalCommand)  # the typed properties the terms read
    for key, name in (
        ("phase", "step_phase"),
        ("d_nav", "nav_distance"),
        ("d_nav_prev", "nav_distance_prev"),
        ("in_nav", "in_nav_region"),
        ("d_obj", "object_distance"),
        ("nav_success", "nav_success"),
        ("reloc_success", "reloc_success"),
        ("fallen", "fallen"),
        ("scene_force", "scene_force"),
    ):
        assert cmd.metrics[key] is getattr(cmd, name), key  # metrics (logs, eval) is a view of the same tensors
    assert cmd.nav_success.tolist() == [True, False, False]
    assert cmd.step_phase.tolist() == [NAV, NAV, NAV]  # the step's rewards are the navigation phase's
    assert cmd.phase.tolist() == [RELOC, NAV, NAV]
    env.sim.root_pos[0, :2] = obj[0, :2] + 3.0  # walking away again does not switch back
    for _ in range(2):
        cmd.compute_metrics(cmd.next_target())
        assert cmd.nav_success.tolist() == [False, False, False]  # paid once
    assert cmd.phase.tolist() == [RELOC, NAV, NAV]
    goal = cmd.goal_tensor()
    from chip.context.goal import human_goal, object_goal

    root, quat = env.sim.root_pos, env.sim.root_quat
    assert torch.allclose(goal[0], object_goal(root, quat, cmd.target)[0])  # phase 1: the 3-D object goal
    assert torch.allclose(goal[1], human_goal(root, quat, cmd.nav_goal_xy())[1]) and goal[1, 2] == 0.0  # planar


def test_relocation_success_needs_the_hold_and_a_fall_is_reported():
    cmd, env = command("relocation")
    assert cmd.phase.tolist() == [RELOC] * 3
    i = torch.arange(3)
    env.sim.object_pos_w[i, cmd.object_index] = cmd.target + torch.tensor([0.1, 0.0, 0.0])  # 0.1 m < 0.15 m
    env.sim.root_pos[:, 2] = torch.tensor([0.7, 0.2, 0.19])  # fall_height 0.2: at it is not a fall, below is
    steps = int(round(cmd.task_cfg.hold_s / env.dt))  # 125
    assert cmd.hold_steps == steps == 125
    for k in range(steps):
        cmd.compute_metrics(cmd.next_target())
        assert cmd.reloc_success.any() == (k == steps - 1), k
    assert cmd.fallen.tolist() == [False, False, True]
    env.sim.object_pos_w[0, cmd.object_index[0], 0] += 0.2  # leaving the radius restarts the timer
    cmd.compute_metrics(cmd.next_target())
    assert cmd.hold[0] == 0 and cmd.hold[1] == steps + 1


def test_navigation_improvement_uses_last_steps_distance():
    cmd, env = command("navigation")
    d0 = (env.sim.root_pos[:, :2] - cmd.target[:, :2]).norm(dim=-1)
    assert torch.allclose(cmd.nav_prev, d0)
    step = 0.05 * (cmd.target[:, :2] - env.sim.root_pos[:, :2]) / d0[:, None]
    env.sim.root_pos[:, :2] += step
    cmd.compute_metrics(cmd.next_target())
    assert torch.allclose(cmd.nav_distance_prev - cmd.nav_distance, torch.full((3,), 0.05), atol=1e-5)
    env.sim.root_pos[0, :2] = cmd.target[0, :2] + 0.1  # 0.14 m < 0.15 m: success, paid once
    hits = []
    for _ in range(3):
        cmd.compute_metrics(cmd.next_target())
        hits.append(cmd.nav_success.tolist())
    assert hits == [[True, False, False], [False, False, False], [False, False, False]]
    assert cmd.phase.tolist() == [NAV] * 3  # navigation never switches


@pytest.mark.parametrize("task", ["navigation", "relocation", "compositional"])
def test_starts_objects_and_targets_lie_on_free_floor_in_range(task):
    cmd, env = command(task, n=64)
    c, rooms = cmd.task_cfg, [get_scene(s) for s in ROOMS]
    start = env.sim.root_pos[:, :2]
    for e in range(64):
        lay = rooms[int(cmd.scene[e])]
        pts = [start[e].numpy(), cmd.target[e, :2].numpy()]
        margin = 0.25  # clearance ≥ 0.45 m (5 cm cells) ⇒ outside each footprint grown by 0.4 / √2 (square growth)
        if task != "navigation":
            obj = env.sim.object_pos_w[e, cmd.object_index[e], :2]
            pts.append(obj.numpy())
            assert lay.clearance_at(obj.numpy()[None])[0] >= float(cmd.obj_radius[cmd.object_index[e]]), e
        inside = boxes_contain(lay.box_pos, lay.box_half, lay.box_yaw, np.array(pts), margin)
        assert not inside.any(), (task, e)
    if task == "navigation":
        d = (cmd.target[:, :2] - start).norm(dim=-1)
        lo, hi = c.nav_distance
    else:
        obj = env.sim.object_pos_w[torch.arange(64), cmd.object_index]
        d = (cmd.target[:, :2] - obj[:, :2]).norm(dim=-1)
        lo, hi = c.reloc_distance
    assert ((d >= lo) & (d <= hi)).all(), d


def test_sample_point_range_and_fallback():
    pts = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [5.0, 0.0]]]).repeat(200, 1, 1)
    ok = torch.tensor([[True, True, True, False]]).repeat(200, 1)
    got = sample_point(pts, ok, torch.zeros(200, 2), 0.5, 2.5, torch.Generator().manual_seed(0))
    assert set(got[:, 0].tolist()) == {1.0, 2.0}  # both in range, uniform; the inadmissible point never
    got = sample_point(pts, ok, torch.zeros(200, 2), 4.0, 6.0)
    assert set(got[:, 0].tolist()) == {2.0}  # none admissible in range: the admissible one nearest the range


def test_splits_are_disjoint_and_checked():
    assert split_scenes("heldout") == SCENE_IDS_HELDOUT and not set(SCENE_IDS_TRAIN) & set(SCENE_IDS_HELDOUT)
    with pytest.raises(ValueError, match="not in split 'train'"):
        split_scenes("train", ["room_045"])
    pools = ScenePools.build(["room_040"], 64, 0.45, "cpu")
    assert pools.point_valid.all() and (pools.clearance >= 0.45).all()


def test_context_masks_object_modalities_until_the_switch():
    from chip.context import BPS, ContextSchema
    from chip.envs.tasks.context import TaskContext

    cmd, env = command("compositional")
    env.heightmap = lambda: torch.zeros(3, 16, 16)  # the env core's one cast per refresh
    env.command = cmd
    schema = ContextSchema()
    prompts = torch.nn.functional.normalize(torch.randn(4, 384), dim=-1)
    context = TaskContext(env, schema, BPS(), prompts)
    col = {n: schema.index(n) for n in schema.names}
    cmd.next_target()  # the env core refreshes the target (and the goal tensor) before the observations
    ctx, avail = context()
    assert (
        avail[:, col["height"]].all() and avail[:, col["human_goal"]].all() and not avail[:, col["object_goal"]].any()
    )
    for m in ("bps", "prox", "text"):  # navigation phase: object features and text absent
        assert not avail[:, col[m]].any(), m
    assert not ctx["human_goal"][:, 2:].any() and ctx["human_goal"][:, :2].norm(dim=-1).max() <= 4.0 + 1e-5
    cmd.phase[1] = RELOC
    cmd.next_target()
    ctx, avail = context()
    for m in ("bps", "prox", "text", "object_goal"):
        assert avail[:, col[m]].tolist() == [False, True, False], m
    assert avail[:, col["human_goal"]].tolist() == [True, False, True]  # one goal token per env
    assert torch.allclose(ctx["text"][1], prompts[cmd.prompt[1]]) and not ctx["object_goal"][1, 3:].any()
    rel = ctx["object_goal"][1, :3]  # heading frame = world frame here (identity root): target − root, unclipped
    assert torch.allclose(rel, cmd.target[1] - env.sim.root_pos[1], atol=1e-5)


def test_video_markers_are_added_to_the_rendered_scene():
    import mujoco

    from chip.stages.stage3_video import NAV_RGBA, TARGET_RGBA, GoalVideo, MarkerRenderer

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='plane' size='1 1 .1'/></worldbody></mujoco>")
    stub = SimpleNamespace(scene=mujoco.MjvScene(model, maxgeom=10), update_scene=lambda *a, **k: None)
    stub.scene.ngeom = 1
    r = MarkerRenderer(stub)
    r.markers = [(np.array([1.0, 2.0, 0.05]), 0.08, NAV_RGBA)]
    r.update_scene()
    assert stub.scene.ngeom == 2 and np.allclose(stub.scene.geoms[1].pos, [1.0, 2.0, 0.05])
    assert stub.scene.geoms[1].type == mujoco.mjtGeom.mjGEOM_SPHERE and r.scene is stub.scene  # rest: the renderer's
    cmd, env = command("compositional")
    env.command = cmd
    marks = GoalVideo.markers(SimpleNamespace(env=env, env_id=0))
    assert [m[2] for m in marks] == [NAV_RGBA, TARGET_RGBA]  # phase 0: the object to walk to + its target
    cmd.phase[0] = RELOC
    assert [m[2] for m in GoalVideo.markers(SimpleNamespace(env=env, env_id=0))] == [TARGET_RGBA]
