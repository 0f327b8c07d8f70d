"""Stage-III rollout video: ``chip.eval.video.VideoRecorder`` of one world with the task's goal markers drawn in.

Markers are spheres added to the renderer's scene after MuJoCo fills it (``MarkerRenderer.update_scene``):
green = the navigation goal (phase 0), blue = the object's target (relocation / compositional).
"""

from __future__ import annotations

import mujoco
import numpy as np

from chip.eval.video import VideoRecorder

NAV_RGBA = (0.1, 0.9, 0.2, 0.8)
TARGET_RGBA = (0.2, 0.4, 1.0, 0.6)


class MarkerRenderer:
    """Wraps a ``mujoco.Renderer``: ``update_scene`` then appends ``markers`` [(xyz (3,), radius, rgba)]."""

    def __init__(self, renderer) -> None:
        self._renderer, self.markers = renderer, []

    def update_scene(self, *args, **kwargs) -> None:
        self._renderer.update_scene(*args, **kwargs)
        scene = self._renderer.scene
        for pos, radius, rgba in self.markers:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom],
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([radius, 0, 0]),
                np.asarray(pos, dtype=np.float64),
                np.eye(3).ravel(),
                np.asarray(rgba, np.float32),
            )
            scene.geoms[scene.ngeom].category = mujoco.mjtCatBit.mjCAT_DECOR
            scene.ngeom += 1

    def __getattr__(self, name: str):
        return getattr(self._renderer, name)


class GoalVideo(VideoRecorder):
    """Records world ``env_id`` of a task env with its goal markers (``capture_task``)."""

    def __init__(self, env, env_id: int = 0, width: int = 640, height: int = 480) -> None:
        super().__init__(env.sim, env_id, width, height)
        self.env = env
        # from above the 1.5 m walls: a camera behind the robot at the default -20° often sits outside the room
        self.camera.distance, self.camera.elevation = 4.5, -60.0
        if self.ok:
            self.renderer = MarkerRenderer(self.renderer)

    def markers(self) -> list[tuple[np.ndarray, float, tuple]]:
        """The markers of world ``env_id`` now: its navigation goal in phase 0, its object target if any."""
        cmd, i = self.env.command, self.env_id
        out = []
        if int(cmd.phase[i]) == 0:
            xy = cmd.nav_goal_xy()[i].detach().cpu().numpy()
            out.append((np.array([xy[0], xy[1], 0.05]), 0.08, NAV_RGBA))
        if cmd.uses_objects:
            out.append((cmd.target[i].detach().cpu().numpy(), 0.1, TARGET_RGBA))
        return out

    def capture_task(self) -> None:
        if self.ok:
            self.renderer.markers = self.markers()
        self.capture()
