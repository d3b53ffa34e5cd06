"""Headless render speed at 1280x720 on whatever EGL gives (llvmpipe on a CPU-only machine).

`python -m realtime.render.bench [--quick]` prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from .headless import HeadlessCanvas
from .renderer import DanceScene, SkeletonRenderer
from .synthetic import synthetic_dance
from .timeline import BeatPulse, PoseTimeline

_SIZE = (1280, 720)
_DISPLAY_FPS = 60.0


def run(quick: bool) -> dict:
    """Times draw + glFinish per frame (what a window pays before the swap) and, separately, the
    RGB read-back that video export adds. Frames are drawn at 60 Hz render times between 25 fps
    model frames with a beat every 0.5 s, so interpolation and the pulse are exercised."""
    frames = 90 if quick else 600
    poses = synthetic_dance(int(frames / _DISPLAY_FPS * 25) + 2)
    with HeadlessCanvas(_SIZE) as canvas:
        renderer = SkeletonRenderer(canvas.ctx)
        beats = BeatPulse(beats=np.arange(0.0, frames / _DISPLAY_FPS + 1.0, 0.5))
        scene = DanceScene(renderer, PoseTimeline.from_array(poses), beats)
        for index in range(5):
            scene.draw(index / _DISPLAY_FPS, _SIZE)
        canvas.finish()
        draw_s, read_s = [], []
        start = time.perf_counter()
        for index in range(frames):
            t0 = time.perf_counter()
            scene.draw(index / _DISPLAY_FPS, _SIZE)
            canvas.finish()
            draw_s.append(time.perf_counter() - t0)
        total = time.perf_counter() - start
        for _ in range(min(frames, 60)):
            t0 = time.perf_counter()
            canvas.read_rgb()
            read_s.append(time.perf_counter() - t0)
        gl_renderer = canvas.ctx.info["GL_RENDERER"]
        renderer.release()
    draw_ms = np.array(draw_s) * 1e3
    read_ms = float(np.median(read_s) * 1e3)
    return {
        "render_size": f"{_SIZE[0]}x{_SIZE[1]}",
        "gl_renderer": gl_renderer,
        "frames": frames,
        "render_fps": round(frames / total, 1),
        "render_frame_ms_median": round(float(np.median(draw_ms)), 2),
        "render_frame_ms_p99": round(float(np.percentile(draw_ms, 99)), 2),
        "readback_ms_median": round(read_ms, 2),
        "render_with_readback_fps": round(1e3 / (float(np.median(draw_ms)) + read_ms), 1),
        "goal_fps": 60,
        # llvmpipe shares the CPU with everything else running: read the figures against this.
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "cpu_count": os.cpu_count(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="90 frames instead of 600")
    print(json.dumps(run(parser.parse_args().quick)))


if __name__ == "__main__":
    main()
