"""The demo groove is synthesised as it is read: the same samples whatever the read sizes, and
a groove of any length costs the same memory to play."""

import tracemalloc

import numpy as np

from realtime.audio import FileSource
from realtime.groove import DemoGroove, demo_groove


def test_read_sizes_do_not_change_the_groove() -> None:
    whole = demo_groove(22050, 20.0, seed=3)
    assert whole.size == 20 * 22050 and whole.dtype == np.float32
    groove = DemoGroove(22050, 20.0, seed=3)
    rng = np.random.default_rng(0)
    pieces = []
    while (piece := groove.read(int(rng.integers(1, 30000)))).size:
        pieces.append(piece)
    np.testing.assert_allclose(np.concatenate(pieces), whole, atol=1e-6)
    assert 0.3 < np.abs(whole).max() < 1.0  # a fixed level, clear of clipping


def test_a_two_hour_groove_plays_in_constant_memory() -> None:
    tracemalloc.start()
    try:
        with FileSource(DemoGroove(44100, 7200.0), block_size=FileSource.FAST_BLOCK) as source:
            assert source.duration == 7200.0
            for _ in range(40):  # a minute of it
                assert source.read() is not None
            _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 40e6  # the whole groove would be 1.27 GB of float32
