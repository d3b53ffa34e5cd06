"""Benchmark of the audio front end: capture handling + causal mel + online beats, on one core.

Replays a file through exactly what the live analysis thread does per audio block (the callback's
ring push, the pop with its health check, the mel, the tracker) and times each block.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from realtime.audio import FileSource, InputHealth
from realtime.capture import SampleRing
from realtime.beats.tracker import BeatTracker
from realtime.mel import MelConfig, StreamingMel


def _demo_signal(sample_rate: int, seconds: float) -> np.ndarray:
    """Kick/hat pattern at 124 BPM with a bass line: stands in when no file is given."""
    t = np.arange(int(seconds * sample_rate)) / sample_rate
    beat = 60.0 / 124.0
    phase = t % beat
    kick = np.sin(2 * np.pi * 55 * phase) * np.exp(-phase * 30)
    hat_phase = (t + beat / 2) % beat
    hat = np.random.default_rng(0).standard_normal(t.size) * np.exp(-hat_phase * 80) * 0.2
    bass = 0.2 * np.sin(2 * np.pi * 110 * t) * (np.sin(2 * np.pi * t / (4 * beat)) > 0)
    return (0.5 * (kick + hat + bass)).astype(np.float32)


def mel_choice(seconds: float = 20.0) -> dict:
    """Why the mel is numpy's FFT: cost per frame against aubio's pvoc + filterbank, at 22.05 kHz /
    25 fps where aubio's fixed integer hop (882) works at all."""
    import aubio

    rate, hop = 22050, 882
    signal = _demo_signal(rate, seconds)
    mel = StreamingMel(MelConfig(rate))
    began = time.perf_counter()
    for i in range(0, signal.size - hop + 1, hop):
        mel.process(signal[i:i + hop])
    numpy_us = (time.perf_counter() - began) / mel.frames_emitted * 1e6
    pvoc = aubio.pvoc(1024, hop)
    bank = aubio.filterbank(80, 1024)
    bank.set_mel_coeffs(float(rate), 0.0, 8000.0)
    frames = 0
    began = time.perf_counter()
    for i in range(0, signal.size - hop + 1, hop):
        np.log(bank(pvoc(signal[i:i + hop])) + 1e-6)
        frames += 1
    aubio_us = (time.perf_counter() - began) / frames * 1e6
    return {"mel_numpy_frame_us": round(numpy_us, 1), "mel_aubio_pvoc_frame_us": round(aubio_us, 1)}


def run(quick: bool = False, path: Path | None = None, sample_rate: int = 48000,
        block_size: int = 256, fps: int = 25) -> dict:
    """Per-block and per-video-frame cost (µs, median/p99) and the real-time factor."""
    if path is not None:
        with FileSource(path, block_size=1 << 16) as source:
            sample_rate = source.sample_rate
            parts = []
            while (block := source.read()) is not None:
                parts.append(block.samples)
        signal = np.concatenate(parts)
    else:
        signal = _demo_signal(sample_rate, 20.0 if quick else 120.0)
    ring = SampleRing(2 * sample_rate)
    health = InputHealth()
    mel = StreamingMel(MelConfig(sample_rate, fps))
    tracker = BeatTracker(sample_rate)
    costs = np.empty(signal.size // block_size)
    frame_of_block = np.empty(costs.size, dtype=np.int64)
    for i in range(costs.size):
        chunk = signal[i * block_size:(i + 1) * block_size]
        t0 = time.perf_counter()
        ring.push(chunk)
        start, samples, _ = ring.pop(ring.capacity)
        health.inspect(samples)
        mel.process(samples)
        tracker.process(samples, start)
        costs[i] = time.perf_counter() - t0
        frame_of_block[i] = mel.frames_emitted
    per_frame = np.bincount(frame_of_block, weights=costs)[1:-1]  # drop partial first/last
    us = 1e6
    return {
        "frontend_sample_rate": sample_rate,
        "frontend_block_size": block_size,
        "frontend_block_cost_us_median": round(float(np.median(costs)) * us, 2),
        "frontend_block_cost_us_p99": round(float(np.percentile(costs, 99)) * us, 2),
        "frontend_frame_cost_us_median": round(float(np.median(per_frame)) * us, 2),
        "frontend_frame_cost_us_p99": round(float(np.percentile(per_frame, 99)) * us, 2),
        "frontend_realtime_factor": round(signal.size / sample_rate / float(costs.sum()), 1),
        "frontend_seconds_analysed": round(signal.size / sample_rate, 1),
        **mel_choice(10.0 if quick else 30.0),
    }
