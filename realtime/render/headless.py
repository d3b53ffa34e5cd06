"""Headless rendering through Mesa EGL: no display needed (tests, offline video, benchmarks)."""
from __future__ import annotations

import moderngl
import numpy as np


class HeadlessCanvas:
    """A standalone EGL context with an RGB framebuffer of a fixed size."""

    def __init__(self, size: tuple[int, int]) -> None:
        width, height = size
        if width < 2 or height < 2:
            raise ValueError(f"canvas size must be at least 2x2, got {width}x{height}")
        self.size = (int(width), int(height))
        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        self.framebuffer = self.ctx.simple_framebuffer(self.size, components=4)
        self.framebuffer.use()

    def use(self) -> None:
        self.framebuffer.use()

    def finish(self) -> None:
        """Waits until the GPU (llvmpipe threads) has drawn everything queued."""
        self.ctx.finish()

    def read_rgb(self) -> np.ndarray:
        """The framebuffer as a top-down uint8 image [height, width, 3]."""
        width, height = self.size
        data = self.framebuffer.read(components=3, alignment=1)
        return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3)[::-1]

    def release(self) -> None:
        self.framebuffer.release()
        self.ctx.release()

    def __enter__(self) -> HeadlessCanvas:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
