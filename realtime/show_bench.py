"""Benchmarks of the whole show: replay speed, live per-frame cost, audio-to-OSC latency, soak.

Live figures go through a real device: a JACK dummy server of our own, the capture process,
the engine, the OSC feed, and a UDP listener, all on this machine. A JACK client (the
"player") injects clicks into the capture port and notes when each was written; the listener
notes when the OSC bundle of the frame containing it arrives.
"""

from __future__ import annotations

import os
import resource
import threading
import time

import numpy as np

from realtime.audio import FileSource, LiveSource
from realtime.dance import DEFAULT_MODEL, BeatPhase, DanceRuntime, parse_style
from realtime.engine import Engine, ShowFrame
from realtime.groove import demo_groove, demo_groove_wav
from realtime.jackd import JackPlayer, JackServer, capture_ports
from realtime.mel import MelConfig
from realtime.osc.peer import RecordingPeer
from realtime.osc.sender import OscFeed
from realtime.outputs import OscSink

FPS = 25
MODEL = [DEFAULT_MODEL]  # the shipped model; benchmarks of another set it here


def on_one_core(work) -> None:
    """Run `work` with this thread pinned to one CPU (the capture process and jackd stay free)."""
    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    work()


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _percentiles(values: list[float], name: str, unit: str) -> dict:
    data = np.asarray(values or [np.nan])
    return {f"{name}_{unit}_median": round(float(np.nanmedian(data)), 2),
            f"{name}_{unit}_p99": round(float(np.nanpercentile(data, 99)), 2)}


def replay(seconds: float = 180.0) -> dict:
    """A 3-minute song through the engine as fast as it goes: analysis + model, no outputs."""
    source = FileSource(demo_groove_wav(44100, seconds), block_size=FileSource.FAST_BLOCK)
    runtime = DanceRuntime(MODEL[0], fps=FPS, mel_config=MelConfig(source.sample_rate, FPS))
    engine = Engine(source, runtime, fps=FPS)
    began = time.perf_counter()
    engine.run()
    wall = time.perf_counter() - began
    return {"replay_seconds": seconds, "replay_wall_s": round(wall, 2),
            "replay_realtime_factor": round(seconds / wall, 1),
            **_percentiles(engine.stats.frame_costs_us, "replay_frame_cost", "us")}


def pacing_floor(seconds: float) -> dict:
    """What this machine does to work paced at the frame rate, with nothing of the show running:
    one model step with fixed inputs, back to back (warm caches) and once per frame period on a
    sleeping thread (as the engine runs it), plus how late the thread wakes. On a shared VM the
    paced figure is several times the warm one (other tenants evict the caches between frames)
    and the wake-up lateness bounds every live p99 below."""
    config = MelConfig(48000, FPS)
    runtime = DanceRuntime(MODEL[0], fps=FPS, mel_config=config)
    mel = np.full(config.n_mels, -5.0, np.float32)
    beat = BeatPhase(False, 0.5, 0.5)
    style = parse_style("waltz", runtime.styles)
    style.flags.writeable = False  # as the engine passes it: one read-only array
    step = lambda: runtime.step(mel, beat, style)
    result: dict = {}

    def measure() -> None:
        for _ in range(50):
            step()
        warm = []
        for _ in range(500):
            began = time.perf_counter()
            step()
            warm.append((time.perf_counter() - began) * 1e6)
        paced, late = [], []
        due = time.monotonic()
        for _ in range(int(seconds * FPS)):
            due += 1.0 / FPS
            time.sleep(max(0.0, due - time.monotonic()))
            late.append((time.monotonic() - due) * 1000)
            began = time.perf_counter()
            step()
            paced.append((time.perf_counter() - began) * 1e6)
        result.update({**_percentiles(warm, "floor_step_warm", "us"),
                       **_percentiles(paced, "floor_step_paced", "us"),
                       **_percentiles(late, "floor_wake_late", "ms"),
                       "floor_wake_late_ms_max": round(max(late), 2)})

    thread = threading.Thread(target=on_one_core, args=(measure,))
    thread.start()
    thread.join()
    return result


def frame_arrivals(peer: RecordingPeer) -> dict[int, float]:
    """When each frame's first bundle reached the peer (monotonic seconds), by frame index."""
    arrivals: dict[int, float] = {}
    for arrived, messages in peer.packets:
        for message in messages:
            if message.address.endswith("/frame"):
                arrivals.setdefault(int(message.args[0]), arrived)
    return arrivals


class FrameLog:
    """Engine-side sink: each frame's level, so the bench can tell which frame heard a click."""

    def __init__(self) -> None:
        self.levels: dict[int, float] = {}

    def process(self, frame: ShowFrame) -> None:
        self.levels[frame.index] = frame.level


class ClickPlayer(JackPlayer):
    """Plays silence with a click every `interval` s, noting the monotonic time each click is written."""

    def __init__(self, sample_rate: int, interval: float, count: int) -> None:
        click = np.zeros(int(interval * sample_rate), np.float32)
        click[:64] = 0.8
        super().__init__(np.tile(click, count), name="choreo-clicks")
        self.period = click.size
        self.click_times: list[float] = []

    def _process(self, frames: int) -> None:
        before = self.position
        now = time.monotonic()
        super()._process(frames)
        if self.start_frame is None:
            return
        offset = (-before) % self.period
        if before < self.total and offset < frames:
            self.click_times.append(now + offset / self.sample_rate)


def click_latencies(click_times: list[float], loud_arrivals: list[float], interval: float) -> list[float]:
    """ms from each click to the first click-frame bundle that arrived after it (within half the
    click interval): matching by time, so a click whose frame went unheard or unsent costs that
    click only, not a shift of every later pair."""
    arrivals = np.sort(np.asarray(loud_arrivals, np.float64))
    latencies = []
    for click in click_times:
        at = int(np.searchsorted(arrivals, click))
        if at < arrivals.size and arrivals[at] - click < interval / 2:
            latencies.append((arrivals[at] - click) * 1000)
    return latencies


def live(seconds: float, server: JackServer) -> dict:
    """Clicks through JACK -> capture -> engine -> OSC -> listener: latency, chain cost, RSS."""
    interval = 1.0
    source = LiveSource(device="system", sample_rate=server.sample_rate, block_size=server.period)
    ports = [p for p in capture_ports() if p.endswith(":in_0")]
    listener = RecordingPeer()
    runtime = DanceRuntime(MODEL[0], fps=FPS, mel_config=MelConfig(source.sample_rate, FPS))
    feed = OscFeed([f"127.0.0.1:{listener.port}"])
    log = FrameLog()
    engine = Engine(source, runtime, fps=FPS, sinks=[log, OscSink(feed, runtime.styles)])
    thread = threading.Thread(target=on_one_core, args=(engine.run,), daemon=True)
    thread.start()
    time.sleep(0.5)
    player = ClickPlayer(source.sample_rate, interval, int(seconds / interval))
    rss_start = rss_mb()
    player.play(ports[-1:])
    player.done.wait(seconds + 5)
    time.sleep(0.3)
    engine.stop()
    thread.join(5)
    player.close()
    source.close()
    listener.close()
    feed.close()
    # The frame that heard click i: the first loud frame after a quiet one.
    indices = sorted(log.levels)
    threshold = float(np.median(list(log.levels.values()))) + 5.0  # ~22 dB above the silence
    loud = [i for i in indices if log.levels[i] > threshold and log.levels.get(i - 1, threshold) <= threshold]
    arrivals = frame_arrivals(listener)
    latencies = click_latencies(player.click_times, [arrivals[i] for i in loud if i in arrivals],
                                interval)
    stats = engine.stats
    return {"live_seconds": seconds, "clicks": len(player.click_times), "clicks_matched": len(latencies),
            **_percentiles(latencies, "audio_to_osc_latency", "ms"),
            **_percentiles(list(stats.frame_costs_us)[FPS:], "frame_cost", "us"),
            "deadline_misses": stats.deadline_misses, "xruns": source.health.xruns,
            "rss_mb_start": round(rss_start, 1), "rss_mb": round(rss_mb(), 1)}


def soak(minutes: float, server: JackServer) -> dict:
    """The demo groove, looped, at real-time pace through JACK for `minutes`: misses, RSS, health."""
    source = LiveSource(device="system", sample_rate=server.sample_rate, block_size=server.period)
    ports = [p for p in capture_ports() if p.endswith(":in_0")]
    runtime = DanceRuntime(MODEL[0], fps=FPS, mel_config=MelConfig(source.sample_rate, FPS))
    speeds: list[float] = []
    previous: list[np.ndarray] = []

    class Health:
        def process(self, frame: ShowFrame) -> None:
            if previous:
                speeds.append(float(np.mean(np.linalg.norm(frame.pose - previous[0], axis=1))) * FPS)
            previous[:] = [frame.pose]

    engine = Engine(source, runtime, fps=FPS, sinks=[Health()])
    thread = threading.Thread(target=on_one_core, args=(engine.run,), daemon=True)
    thread.start()
    loop = demo_groove(server.sample_rate, 60.0)
    player = JackPlayer(loop, name="choreo-soak", loops=int(np.ceil(minutes)))
    player.play(ports[-1:])
    rss_samples = []
    end = time.monotonic() + minutes * 60
    while time.monotonic() < end and not player.done.is_set():
        time.sleep(min(10.0, max(0.0, end - time.monotonic())))
        rss_samples.append(round(rss_mb(), 1))
    engine.stop()
    thread.join(5)
    player.close()
    source.close()
    minute = FPS * 60
    per_minute = [float(np.mean(speeds[i:i + minute])) for i in range(0, len(speeds), minute)]
    return {"soak_minutes": minutes, "soak_frames": engine.stats.frames,
            "soak_deadline_misses": engine.stats.deadline_misses, "soak_xruns": source.health.xruns,
            "soak_dropouts": source.health.dropouts, "soak_rss_mb": rss_samples,
            "soak_rss_growth_mb": round(rss_samples[-1] - rss_samples[0], 1) if rss_samples else None,
            "soak_mean_joint_speed_m_s_per_minute": [round(v, 3) for v in per_minute],
            **_percentiles(list(engine.stats.frame_costs_us)[FPS:], "soak_frame_cost", "us")}


def run(quick: bool = False, soak_minutes: float = 0.0) -> dict:
    result: dict = {}
    replay_thread = threading.Thread(target=on_one_core, args=(lambda: result.update(replay(60.0 if quick else 180.0)),))
    replay_thread.start()
    replay_thread.join()
    result.update(pacing_floor(10.0 if quick else 30.0))
    with JackServer(name=f"choreo-bench-{threading.get_native_id()}") as server:
        server.activate()
        result.update(live(10.0 if quick else 60.0, server))
        if soak_minutes:
            result.update(soak(soak_minutes, server))
    return result
