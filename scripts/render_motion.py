"""Render a motion clip (robot, objects, scene) with MuJoCo's offscreen renderer to a GIF/MP4 and a contact sheet.

    MUJOCO_GL=osmesa python scripts/render_motion.py data/corpus/scene/scene_0000.npz --out a.gif --sheet a.png

The robot is drawn with its collision primitives (CHIP ships no G1 meshes); objects use their visual meshes.
MP4 needs ``ffmpeg`` on PATH; GIF needs only Pillow. Without a GL backend the contact sheet falls back to a
matplotlib drawing of FK body positions (``--fallback`` forces it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "osmesa")

import mujoco  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402
from tqdm import tqdm  # noqa: E402

from chip.assets.scenes import get_scene  # noqa: E402
from chip.motion.clip import MotionClip  # noqa: E402
from chip.motion.procedural.world import build_world_spec, set_frame  # noqa: E402


def world_for(clip: MotionClip) -> mujoco.MjModel:
    """Compiled render world: robot primitives visible (group 3), object meshes, scene boxes."""
    spec = build_world_spec(get_scene(clip.scene_id) if clip.scene_id else None, clip.object_assets, visual=True)
    for g in spec.geoms:
        if g.name.startswith("obj") and g.group == 3:
            g.group = 4  # object primitives that have a mesh drawn over them: hidden
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 1280, 960
    return spec.compile()


def render_frames(clip: MotionClip, frames: np.ndarray, width: int, height: int) -> list[np.ndarray]:
    """RGB images (H, W, 3) of the given frame indices, camera following the pelvis."""
    model = world_for(clip)
    data = mujoco.MjData(model)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [1, 1, 1, 1, 0, 0]
    cam = mujoco.MjvCamera()
    cam.distance = 5.5 if clip.scene_id else 3.2
    cam.elevation = -45.0 if clip.scene_id else -20.0
    cam.azimuth = 135.0
    qpos = clip.qpos()
    images = []
    renderer = mujoco.Renderer(model, height, width)
    try:
        for t in tqdm(frames, desc="render", leave=False):
            set_frame(model, data, qpos[t], clip.object_pos[:, t], clip.object_quat[:, t])
            mujoco.mj_forward(model, data)
            cam.lookat[:] = [qpos[t, 0], qpos[t, 1], 0.6]
            renderer.update_scene(data, camera=cam, scene_option=opt)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    return images


def contact_sheet(images: list[np.ndarray], labels: list[str], cols: int = 4) -> Image.Image:
    """Tile images in a grid with a caption on each."""
    h, w = images[0].shape[:2]
    cols = min(cols, len(images))
    rows = int(np.ceil(len(images) / cols))
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    for i, (img, lab) in enumerate(zip(images, labels)):
        tile = Image.fromarray(img)
        ImageDraw.Draw(tile).text((6, 6), lab, fill=(255, 255, 255), stroke_width=2, stroke_fill=(0, 0, 0))
        sheet.paste(tile, ((i % cols) * w, (i // cols) * h))
    return sheet


def fallback_sheet(clip: MotionClip, frames: np.ndarray, path: Path) -> None:
    """Matplotlib contact sheet of FK body positions (no GL needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chip.motion.kinematics import fk_mujoco

    pos, _ = fk_mujoco(clip.qpos()[frames])
    fig, axes = plt.subplots(1, len(frames), figsize=(2.2 * len(frames), 3), subplot_kw={"projection": "3d"})
    for ax, t, p in zip(np.atleast_1d(axes), frames, pos):
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=6)
        c = p[0]
        ax.set(
            xlim=(c[0] - 0.6, c[0] + 0.6),
            ylim=(c[1] - 0.6, c[1] + 0.6),
            zlim=(0, 1.4),
            title=f"{t / clip.fps:.1f}s",
        )
        ax.set_axis_off()
    fig.savefig(path, dpi=80)


def write_video(images: list[np.ndarray], fps: float, path: Path) -> None:
    """GIF via Pillow, MP4 via an ffmpeg pipe."""
    if path.suffix == ".gif":
        frames = [Image.fromarray(im).quantize(colors=128) for im in images]
        frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
        return
    if shutil.which("ffmpeg") is None:
        sys.exit(f"{path}: writing .mp4 needs ffmpeg on PATH; use --out X.gif instead")
    h, w = images[0].shape[:2]
    cmd = ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}"]
    cmd += ["-r", str(fps), "-i", "-", "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(path)]
    subprocess.run(cmd, input=b"".join(im.tobytes() for im in images), check=True)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip", type=Path)
    ap.add_argument("--out", type=Path, help="video file (.gif or .mp4)")
    ap.add_argument("--sheet", type=Path, help="contact-sheet PNG")
    ap.add_argument("--tiles", type=int, default=8)
    ap.add_argument("--size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    ap.add_argument("--video-fps", type=float, default=12.5, help="video frame rate (frames are subsampled)")
    ap.add_argument("--fallback", action="store_true", help="matplotlib FK sheet instead of MuJoCo rendering")
    args = ap.parse_args(argv)
    clip = MotionClip.load(args.clip)
    if args.out is None and args.sheet is None:
        args.sheet = args.clip.with_suffix(".png")
    tiles = np.linspace(0, clip.num_frames - 1, args.tiles).round().astype(int)
    if args.sheet is not None:
        if args.fallback:
            fallback_sheet(clip, tiles, args.sheet)
        else:
            try:
                imgs = render_frames(clip, tiles, *args.size)
            except Exception as err:  # no GL backend: say so and fall back
                print(f"MuJoCo rendering failed ({err}); drawing FK positions with matplotlib instead")
                fallback_sheet(clip, tiles, args.sheet)
            else:
                contact_sheet(imgs, [f"{t / clip.fps:.1f} s" for t in tiles]).save(args.sheet, optimize=True)
        print(f"wrote {args.sheet}")
    if args.out is not None:
        step = max(1, round(clip.fps / args.video_fps))
        frames = np.arange(0, clip.num_frames, step)
        write_video(render_frames(clip, frames, *args.size), clip.fps / step, args.out)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
