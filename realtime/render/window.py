"""The show window: glfw, resizable, vsync, F/F11 toggles fullscreen, Esc/Q closes cleanly; the
performer's keys (`SHOW_KEYS`) go by name to whoever opened it (app.py binds them to the show's
controls).

The GL context is created through EGL (GLFW_CONTEXT_CREATION_API = EGL), the same API as the
headless canvas: mixing an EGL standalone context with a GLX window in one process makes Xlib
abort the process (docs/MACHINE.md).
"""
from __future__ import annotations

from collections.abc import Callable

import glfw
import moderngl


# keys the window hands on by name (`ShowWindow.on_key`), besides its own F/F11 and Esc/Q
SHOW_KEYS = {glfw.KEY_N: "n", glfw.KEY_T: "t", glfw.KEY_UP: "up", glfw.KEY_DOWN: "down"}


class WindowError(RuntimeError):
    """No window could be opened (no display, no GL)."""


class _GlfwLoader:
    """Resolves GL entry points through glfw for the context current on this thread."""

    def load_opengl_function(self, name: str) -> int:
        return glfw.get_proc_address(name) or 0

    def __enter__(self) -> None:
        pass

    def __exit__(self, *exc: object) -> None:
        pass

    def release(self) -> None:
        pass


class ShowWindow:
    """A glfw window with a moderngl context; `run` draws frames until the window is closed."""

    def __init__(self, size: tuple[int, int] = (1280, 720), title: str = "Choreo",
                 vsync: bool = True, fullscreen: bool = False,
                 on_key: Callable[[str], None] | None = None) -> None:
        self.on_key = on_key  # called (on the window's thread) with the name of a SHOW_KEYS key pressed
        glfw.ERROR_REPORTING = "raise"
        try:
            glfw.init()
        except glfw.GLFWError as error:
            raise WindowError(f"cannot open a window: {error}") from None
        glfw.window_hint(glfw.CONTEXT_CREATION_API, glfw.EGL_CONTEXT_API)
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.RESIZABLE, True)
        try:
            self._window = glfw.create_window(size[0], size[1], title, None, None)
        except glfw.GLFWError as error:
            glfw.terminate()
            raise WindowError(f"cannot open a window: {error}") from None
        glfw.make_context_current(self._window)
        glfw.swap_interval(1 if vsync else 0)
        moderngl.init_context(_GlfwLoader())
        self.ctx = moderngl.get_context()
        self._windowed_rect = (*glfw.get_window_pos(self._window), *size)
        glfw.set_key_callback(self._window, self._on_key)
        self.frames = 0
        if fullscreen:
            self.toggle_fullscreen()

    @property
    def framebuffer_size(self) -> tuple[int, int]:
        width, height = glfw.get_framebuffer_size(self._window)
        return int(width), int(height)

    @property
    def is_fullscreen(self) -> bool:
        return bool(glfw.get_window_monitor(self._window))  # a NULL ctypes pointer is falsy

    @property
    def should_close(self) -> bool:
        return bool(glfw.window_should_close(self._window))

    def toggle_fullscreen(self) -> None:
        if self.is_fullscreen:
            x, y, width, height = self._windowed_rect
            glfw.set_window_monitor(self._window, None, x, y, width, height, 0)
            return
        self._windowed_rect = (*glfw.get_window_pos(self._window), *glfw.get_window_size(self._window))
        monitor = glfw.get_primary_monitor()
        mode = glfw.get_video_mode(monitor)
        glfw.set_window_monitor(self._window, monitor, 0, 0, mode.size.width, mode.size.height,
                                mode.refresh_rate)

    def resize(self, size: tuple[int, int]) -> None:
        glfw.set_window_size(self._window, size[0], size[1])

    def request_close(self) -> None:
        glfw.set_window_should_close(self._window, True)

    def _on_key(self, window: object, key: int, scancode: int, action: int, mods: int) -> None:
        if action != glfw.PRESS:
            return
        if key in (glfw.KEY_ESCAPE, glfw.KEY_Q):
            self.request_close()
        elif key in (glfw.KEY_F, glfw.KEY_F11):
            self.toggle_fullscreen()
        elif key in SHOW_KEYS and self.on_key is not None:
            self.on_key(SHOW_KEYS[key])

    def run(self, draw: Callable[[tuple[int, int]], None], max_frames: int | None = None) -> int:
        """Draws frames (draw(framebuffer_size), then swap, paced by vsync) until closed or
        `max_frames` have been shown; a minimised (0-sized) window waits instead of drawing.
        Returns the number of frames shown."""
        shown = 0
        while not self.should_close and (max_frames is None or shown < max_frames):
            glfw.poll_events()
            size = self.framebuffer_size
            if size[0] == 0 or size[1] == 0:
                glfw.wait_events_timeout(0.1)
                continue
            self.ctx.screen.use()
            draw(size)
            glfw.swap_buffers(self._window)
            shown += 1
        self.frames += shown
        return shown

    def close(self) -> None:
        if self._window is not None:
            self.ctx.release()
            glfw.destroy_window(self._window)
            self._window = None
            glfw.terminate()

    def __enter__(self) -> ShowWindow:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
