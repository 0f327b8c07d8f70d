"""Offscreen MuJoCo rendering of one simulated world to MP4 (ffmpeg) or, without ffmpeg, an animated GIF."""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
from pathlib import Path

import mujoco
import numpy as np


class VideoRecorder:
    """Renders world ``env_id`` of a ``chip.sim.WarpSimulator`` with a camera following the pelvis.

    ``ok`` is False (and ``reason`` says why) when no OpenGL backend is available (set MUJOCO_GL=egl or osmesa).
    """

    def __init__(self, sim, env_id: int = 0, width: int = 640, height: int = 480) -> None:
        self.sim, self.env_id = sim, env_id
        # a copy: parked objects far away inflate stat.extent (~500 m), which scales the clip planes (znear
        # = 0.01·extent would hide everything within 5 m); rendering uses a room-sized extent instead
        self.model = copy.deepcopy(sim.world.model)
        self.model.stat.extent = 4.0
        self.data = mujoco.MjData(self.model)
        self.frames: list[np.ndarray] = []
        self.ok, self.reason = True, ""
        try:
            self.renderer = mujoco.Renderer(self.model, height=height, width=width)
        except Exception as e:  # noqa: BLE001 - any GL/context failure means "no video"
            self.ok, self.reason = (
                False,
                f"no OpenGL backend for offscreen rendering ({type(e).__name__}: {e}); "
                "try MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (CPU)",
            )
            return
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 1  # robot (group 3) and object (group 4) collision geoms are the visuals
        self.camera = mujoco.MjvCamera()
        self.camera.distance, self.camera.azimuth, self.camera.elevation = 3.5, 135.0, -20.0

    def capture(self) -> None:
        """Copy world ``env_id``'s state (robot, objects, furniture) and render one frame."""
        if not self.ok:
            return
        s, i = self.sim, self.env_id
        self.data.qpos[:] = s.qpos[i].detach().cpu().numpy()
        if self.model.nmocap:
            self.data.mocap_pos[:] = s.mocap_pos[i].detach().cpu().numpy()
            self.data.mocap_quat[:] = s.mocap_quat[i].detach().cpu().numpy()
        geoms = getattr(s.world, "scene_geom_ids", np.zeros(0, dtype=np.int64))
        if len(geoms) and hasattr(s, "_geom_size"):
            self.model.geom_size[geoms] = s._geom_size[i, geoms].detach().cpu().numpy()
        mujoco.mj_forward(self.model, self.data)
        self.camera.lookat[:] = self.data.qpos[:3]
        self.renderer.update_scene(self.data, camera=self.camera, scene_option=self.option)
        self.frames.append(self.renderer.render().copy())

    def save(self, path: str | Path, fps: float) -> Path | None:
        """Write the frames; MP4 via ffmpeg when on PATH, else a GIF next to ``path``. Returns the file.

        Atomic: written to a hidden ``.<name>.<pid>.tmp`` beside the target (the pattern ``clean_stale_tmp``
        removes after a kill), then renamed over it; an error or a signal midway leaves any previous video
        intact and removes the temp file."""
        if not self.ok or not self.frames:
            print(f"[video] skipped: {self.reason or 'no frames'}")
            return None
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        h, w, _ = self.frames[0].shape
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg:
            cmd = [
                ffmpeg,
                "-y",
                "-loglevel",
                "error",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
                "-s",
                f"{w}x{h}",
                "-r",
                f"{fps:g}",
                "-i",
                "-",
                "-pix_fmt",
                "yuv420p",
                "-vcodec",
                "libx264",
                "-f",
                "mp4",
            ]
            frames = np.stack(self.frames).tobytes()
            return _write_atomic(path, lambda tmp: subprocess.run([*cmd, str(tmp)], input=frames, check=True))
        from PIL import Image

        gif = path.with_suffix(".gif")
        images = [Image.fromarray(f) for f in self.frames]
        _write_atomic(
            gif,
            lambda tmp: images[0].save(
                tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
            ),
        )
        print(f"[video] ffmpeg not found on PATH; wrote an animated GIF instead: {gif}")
        return gif


def _write_atomic(path: Path, write) -> Path:
    """``write(tmp)`` to ``.<name>.<pid>.tmp`` beside ``path``, then rename it over ``path``; the temp file is
    removed if ``write`` fails or is interrupted."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
