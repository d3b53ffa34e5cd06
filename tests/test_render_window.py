"""A real glfw window on the X display (Xvfb from tools/with-services.sh), run in a subprocess so
an Xlib abort could only kill the child, never pytest."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from conftest import REPO

# Runs in the child: a headless EGL render first (the pitfall of docs/MACHINE.md is EGL standalone
# followed by a GLX window in one process), then the show window: draw, read the screen back,
# resize, fullscreen on and off, close.
CHILD = r"""
import json
import glfw
import numpy as np
from realtime.render.camera import CameraRig
from realtime.render.headless import HeadlessCanvas
from realtime.render.renderer import DanceScene, SkeletonRenderer
from realtime.render.synthetic import rest_pose, synthetic_dance
from realtime.render.style import RenderStyle
from realtime.render.timeline import PoseTimeline
from realtime.render.window import ShowWindow

report = {}
with HeadlessCanvas((64, 64)) as canvas:
    headless = SkeletonRenderer(canvas.ctx)
    headless.draw(rest_pose(), CameraRig().process(rest_pose(), 0.0), (64, 64))
    report["headless_max"] = int(canvas.read_rgb().max())
    headless.release()

def settle(window):
    for _ in range(30):
        glfw.poll_events()

with ShowWindow((320, 240), title="choreo test", vsync=True) as window:
    report["gl_renderer"] = window.ctx.info["GL_RENDERER"]
    pose = rest_pose()
    scene = DanceScene(SkeletonRenderer(window.ctx), PoseTimeline.from_array(pose[None]))
    draw = lambda size: scene.draw(0.0, size)
    report["shown"] = window.run(draw, max_frames=3)
    width, height = window.framebuffer_size
    image = np.frombuffer(window.ctx.screen.read(components=3, alignment=1), np.uint8).reshape(height, width, 3)[::-1]
    camera = scene.rig.camera()
    column, row = camera.to_image(((pose[3] + pose[4]) / 2)[None], (width, height))[0].astype(int)
    report["upper_arm_pixel"] = image[row, column].tolist()
    report["left_color"] = [round(c * 255) for c in RenderStyle().left_color]
    window.resize((400, 300)); settle(window); window.run(draw, max_frames=1)
    report["resized"] = window.framebuffer_size
    window.toggle_fullscreen(); settle(window); window.run(draw, max_frames=1)
    report["fullscreen"] = [window.is_fullscreen, window.framebuffer_size]
    window.toggle_fullscreen(); settle(window); window.run(draw, max_frames=1)
    report["windowed"] = [window.is_fullscreen, window.framebuffer_size]
    window.request_close()
    report["after_close"] = window.run(draw)
print(json.dumps(report))
"""


@pytest.mark.skipif(not os.environ.get("DISPLAY"),
                    reason="no X display: run under tools/with-services.sh (starts Xvfb)")
def test_show_window_draws_resizes_toggles_fullscreen_and_closes():
    result = subprocess.run([sys.executable, "-c", CHILD], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["headless_max"] > 100
    assert report["shown"] == 3
    assert max(abs(a - b) for a, b in zip(report["upper_arm_pixel"], report["left_color"])) <= 30, report
    assert report["resized"] == [400, 300]
    is_fullscreen, size = report["fullscreen"]
    assert is_fullscreen and size[0] > 400
    assert report["windowed"] == [False, [400, 300]]
    assert report["after_close"] == 0


@pytest.mark.skipif(not os.environ.get("DISPLAY"),
                    reason="no X display: run under tools/with-services.sh (starts Xvfb)")
def test_cli_plays_a_pose_file_in_a_window_and_exits(tmp_path):
    import numpy as np

    from realtime.render.synthetic import synthetic_dance

    np.save(tmp_path / "poses.npy", synthetic_dance(15))      # 0.6 s
    result = subprocess.run([sys.executable, "-m", "realtime.render", str(tmp_path / "poses.npy"), "--window",
                             "--size", "320x180"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]


def test_cli_window_without_a_display_is_one_error_line(tmp_path):
    import numpy as np

    from realtime.render.synthetic import synthetic_dance

    np.save(tmp_path / "poses.npy", synthetic_dance(5))
    env = {key: value for key, value in os.environ.items() if key not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run([sys.executable, "-m", "realtime.render", str(tmp_path / "poses.npy"), "--window"],
                            cwd=REPO, capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot open a window" in lines[0], result.stderr


XDOTOOL = shutil.which("xdotool")
needs_keys = pytest.mark.skipif(not (os.environ.get("DISPLAY") and XDOTOOL),
                                reason="needs an X display and xdotool (tools/install-system-deps.sh, "
                                       "tools/with-services.sh) to press real keys")

# Runs in the child: the window, real key presses through the X server (xdotool's XTEST, after
# focusing the window), what arrives.
KEYS_CHILD = r"""
import json, subprocess, time
import glfw
from realtime.render.window import ShowWindow

def pump(window, seconds=0.5):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        glfw.poll_events(); time.sleep(0.01)

names = []
with ShowWindow((320, 240), title="choreo keys test", vsync=False, on_key=names.append) as window:
    pump(window)
    wid = subprocess.run(["xdotool", "search", "--name", "choreo keys test"], capture_output=True, text=True,
                         check=True).stdout.split()[0]
    subprocess.run(["xdotool", "windowfocus", "--sync", wid], check=True)
    subprocess.run(["xdotool", "key", "n", "t", "Up", "Down", "x"], check=True)
    pump(window)
    report = {"names": list(names)}
    subprocess.run(["xdotool", "key", "f"], check=True); pump(window)
    report["fullscreen"] = window.is_fullscreen
    subprocess.run(["xdotool", "key", "F11"], check=True); pump(window)
    report["windowed"] = not window.is_fullscreen
    subprocess.run(["xdotool", "key", "Escape"], check=True); pump(window)
    report["closing"] = window.should_close
print(json.dumps(report))
"""


@needs_keys
def test_real_key_presses_reach_the_window():
    """F and F11 toggle fullscreen, Esc closes, and the performer's keys (N, T, Up, Down) go by name to
    the window's owner; any other key (X) nowhere."""
    result = subprocess.run([sys.executable, "-c", KEYS_CHILD], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report == {"names": ["n", "t", "up", "down"], "fullscreen": True, "windowed": True, "closing": True}


@needs_keys
def test_app_window_keys_cue_a_new_song_and_set_the_tempo_level(tmp_path):
    """The show in a window: N (a new song) and Up (the tempo x2) pressed on the keyboard reach the
    running engine as the OSC commands do (report.json counts them), with no control port open."""
    out = tmp_path / "show"
    app = subprocess.Popen([sys.executable, "app.py", "--input", "demo", "--window", "--duration", "12",
                            "--osc", "none", "--control-port", "0", "--out", str(out)],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wid = None
        for _ in range(100):  # the window opens once the models are loaded
            found = subprocess.run([XDOTOOL, "search", "--name", "^Choreo$"], capture_output=True, text=True)
            if found.stdout.split():
                wid = found.stdout.split()[0]
                break
            time.sleep(0.1)
        assert wid is not None, "no Choreo window appeared"
        time.sleep(3.0)  # the tracker has locked on the groove by now
        subprocess.run([XDOTOOL, "windowfocus", "--sync", wid], check=True)
        subprocess.run([XDOTOOL, "key", "n"], check=True)
        time.sleep(0.5)
        subprocess.run([XDOTOOL, "key", "Up"], check=True)
        _, stderr = app.communicate(timeout=60)
    finally:
        if app.poll() is None:
            app.kill()
    assert app.returncode == 0, stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["songs"] == 1 and report["tempo_levels"] == 2 and report["tempo_level"] == "by hand", report
