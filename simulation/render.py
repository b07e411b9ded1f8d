"""Off-screen rendering to MP4 (imageio's ffmpeg plugin) or PNG frames.

``MUJOCO_GL`` defaults to ``egl`` (head-less) when :mod:`simulation` is
imported; set it to ``osmesa`` or ``glfw`` beforehand to choose otherwise. Files are written to a temporary name and renamed when complete.
"""
from __future__ import annotations

import os
from pathlib import Path


RENDER_FORMATS = ("mp4", "png", "none")


class FrameWriter:
    """Collects rendered frames of one camera into ``out_dir/name.mp4`` or ``out_dir/frames/``."""

    def __init__(self, scene, out_dir: Path, *, fmt: str = "mp4", camera: str = "side", fps: float = 20.0,
                 height: int = 360, width: int = 480, name: str = "play"):
        if fmt not in RENDER_FORMATS:
            raise ValueError(f"render format must be one of {RENDER_FORMATS}, got {fmt!r}")
        self.fmt, self.camera, self.fps = fmt, camera, float(fps)
        self.out_dir = Path(out_dir)
        self.path: Path | None = None
        self.frames = 0
        if fmt == "none":
            return
        import mujoco

        if camera not in [scene.model.camera(i).name for i in range(scene.model.ncam)]:
            raise ValueError(f"unknown camera {camera!r}")
        self._scene = scene
        self._renderer = mujoco.Renderer(scene.model, height, width)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if fmt == "mp4":
            import imageio.v2 as imageio

            self.path = self.out_dir / f"{name}.mp4"
            self._tmp = self.out_dir / f".{name}.part.mp4"
            self._writer = imageio.get_writer(self._tmp, fps=self.fps, codec="libx264", quality=7,
                                              macro_block_size=8)
        else:
            self.path = self.out_dir / "frames"
            self.path.mkdir(exist_ok=True)

    def capture(self):
        if self.fmt == "none":
            return
        self._renderer.update_scene(self._scene.data, camera=self.camera)
        img = self._renderer.render()
        if self.fmt == "mp4":
            self._writer.append_data(img)
        else:
            import imageio.v2 as imageio

            tmp = self.path / f".frame_{self.frames:05d}.png"
            imageio.imwrite(tmp, img, format="png")
            os.replace(tmp, self.path / f"frame_{self.frames:05d}.png")
        self.frames += 1

    def close(self) -> str | None:
        if self.fmt == "none":
            return None
        self._renderer.close()
        if self.fmt == "mp4":
            self._writer.close()
            os.replace(self._tmp, self.path)
        return str(self.path)


def frame_stride(rate_hz: float, fps: float) -> int:
    """Render every k-th control step so the video runs at about ``fps``."""
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    return max(1, int(round(rate_hz / fps)))

