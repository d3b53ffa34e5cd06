"""Choreo: listens to music and dances to it, on screen and over OSC.

`python app.py` with no arguments is the demo: it dances to the capture device if there is one,
otherwise to a groove it synthesises; it shows a window when there is a display, otherwise it
renders a video; it sends OSC to 127.0.0.1:9000 and prints a summary.
"""

from __future__ import annotations

import signal
import sys


def _interrupted_while_starting(signum: int, _frame: object) -> None:
    """A stop signal before main() takes over: nothing is open yet, so end quietly."""
    print("choreo: interrupted", file=sys.stderr)
    raise SystemExit(128 + signum)


if __name__ == "__main__":  # first, before the slow imports (main() installs its own handler)
    signal.signal(signal.SIGINT, _interrupted_while_starting)
    signal.signal(signal.SIGTERM, _interrupted_while_starting)

# The rest after the handlers, on purpose: importing takes a noticeable part of a second.
import argparse
import json
import math
import os
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

DEFAULT_OSC = "127.0.0.1:9000"
DEMO_SECONDS = 40.0
# the window's performer keys (realtime.render.window.SHOW_KEYS) as control commands (kind, value),
# the same as OSC /choreo/song, /choreo/tempo/double, /choreo/tempo/half and /choreo/tempo/auto
WINDOW_COMMANDS = {"n": ("song", None), "up": ("tempo_level", 2.0), "down": ("tempo_level", 0.5),
                   "t": ("tempo_level", None)}


class UsageError(ValueError):
    """A bad flag, config entry or input, reported as one line."""


def version() -> str:
    try:
        return metadata.version("choreo")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    from realtime.dance import DEFAULT_MODEL

    p = argparse.ArgumentParser(
        prog="choreo", description="Real-time choreographer: hears music, tracks the beat, dances a "
        "3D skeleton on screen and over OSC.",
        epilog="Every flag can also be set in a TOML file given with --config (keys as the long flag "
        "names, with - or _). Flags on the command line win over the file.")
    p.add_argument("--input", default=None, metavar="live|FILE|demo",
                   help="'live' = the capture device; a path = replay that audio file; 'demo' = the "
                   "built-in synthesised groove. Default: live if a capture device exists, else demo.")
    p.add_argument("--device", default=None, metavar="NAME|INDEX",
                   help="capture device by index or (part of its) name; see --list-devices")
    p.add_argument("--list-devices", action="store_true", help="list capture devices and exit")
    p.add_argument("--sample-rate", type=int, default=None, help="capture rate (default: the device's)")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="dance model .onnx (metadata beside it)")
    p.add_argument("--style", default="auto", metavar="auto|NAME|BLEND",
                   help="auto (the default: the music picks the style, see docs/style.md), cha-cha, "
                   "rumba, tango, waltz, or a blend like 'tango=0.7,waltz=0.3'")
    p.add_argument("--fps", type=int, default=25, help="model frames per second (default 25, the training rate)")
    p.add_argument("--osc", action="append", default=None, metavar="HOST:PORT",
                   help=f"send the pose feed here (repeatable; default {DEFAULT_OSC}; 'none' to disable)")
    p.add_argument("--osc-schema", default="flat", choices=["flat", "joints", "osceleton"],
                   help="OSC address layout (see README)")
    p.add_argument("--osc-orientations", action="store_true", help="also send a quaternion per bone")
    p.add_argument("--link", action="store_true",
                   help="join the Ableton Link session and publish the tempo and beat Choreo hears")
    p.add_argument("--link-follow", action="store_true",
                   help="join the Ableton Link session and dance to its tempo and beat (the tracker takes "
                        "over while no other peer is there; OSC P/link/follow switches clocks)")
    p.add_argument("--control-port", type=int, default=9001,
                   help="UDP port of the OSC control listener (0 = off; default 9001)")
    p.add_argument("--control-open", action="store_true",
                   help="accept control from the network (default: 127.0.0.1 only)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--window", action="store_true", default=None, help="show the dancer in a window")
    view.add_argument("--headless", action="store_true", default=None, help="no window")
    p.add_argument("--fullscreen", action="store_true",
                   help="start the window fullscreen (F toggles; N new song, Up/Down tempo x2 / half, T tempo auto)")
    p.add_argument("--record", type=Path, default=None, metavar="FILE.mp4",
                   help="render the dance to a video, with the sound it danced to")
    p.add_argument("--bvh", type=Path, default=None, metavar="FILE.bvh",
                   help="write the dance as BVH motion capture (Blender, MotionBuilder, Unity), as the show runs")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write poses.npy, beats.txt and report.json there, as the show runs")
    p.add_argument("--fast", action="store_true", help="file replay as fast as possible, not at real-time pace")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this much audio (default: the whole file; live runs until stopped)")
    p.add_argument("--seed", type=int, default=0, help="dance seed (same seed + same audio = same dance)")
    p.add_argument("--motion", choices=["matched", "generated"], default=None,
                   help="matched: captured dance chosen live by the model and the beat (default); "
                        "generated: the network's own poses (the research path, for comparison)")
    p.add_argument("--temperature", type=float, default=None, metavar="T",
                   help="sampling temperature of a sampling model (the LSTM-MDN), 0..2: 0 = always "
                        "its most likely pose, 1 = as trained (default: the model's own)")
    p.add_argument("--smoothing", type=float, default=None, metavar="HZ",
                   help="output smoothing cutoff in Hz (a causal low-pass on the poses, about "
                        "1/(2 pi HZ) s of lag); 0 = off (default: the model's own)")
    p.add_argument("--accent", type=float, default=None, metavar="DEPTH",
                   help="beat accent, 0..1: the dance slows to 1 - DEPTH of its speed on each beat "
                        "and speeds up to 1 + DEPTH between beats; 0 = off (default: the model's own)")
    p.add_argument("--foot-pin", action=argparse.BooleanOptionalAction, default=None,
                   help="hold a planted foot on the floor (bending the knee) instead of letting it "
                        "skate (default: the model's own)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE.toml", help="read flags from a TOML file")
    p.add_argument("--version", action="version", version=f"choreo {version()}")
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.config is not None:
        parser.set_defaults(**load_config(args.config, parser))
        args = parser.parse_args(argv)
    return args


def load_config(path: Path, parser: argparse.ArgumentParser) -> dict:
    if not path.is_file():
        raise UsageError(f"config file not found: {path}")
    try:
        table = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise UsageError(f"config file {path} is not valid TOML: {error}") from None
    known = {a.dest: a for a in parser._actions if a.dest not in ("help", "version", "config")}
    values = {}
    for key, value in table.items():
        dest = key.replace("-", "_")
        if dest not in known:
            raise UsageError(f"config file {path}: unknown setting {key!r}")
        action = known[dest]
        value = _config_value(value, action, f"config file {path}: {key}")
        if action.choices is not None and value not in action.choices:
            raise UsageError(f"config file {path}: {key} must be one of {', '.join(action.choices)}")
        values[dest] = value
    return values


def _config_value(value: object, action: argparse.Action, where: str) -> object:
    """A TOML value as its flag takes it; a wrong type is one line naming the setting."""
    if action.nargs == 0 or isinstance(action, argparse.BooleanOptionalAction):  # an on/off flag
        if not isinstance(value, bool):
            raise UsageError(f"{where} must be true or false")
        return value
    if action.dest == "osc":
        value = [value] if isinstance(value, str) else value
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise UsageError(f"{where} must be \"HOST:PORT\" or a list of them")
        return value
    if action.type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{where} must be a whole number, not {value!r}")
        return value
    if action.type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"{where} must be a number, not {value!r}")
        return float(value)
    if action.dest == "device" and isinstance(value, int) and not isinstance(value, bool):
        return str(value)  # a device index
    if not isinstance(value, str):
        raise UsageError(f"{where} must be a string, not {value!r}")
    return Path(value) if action.type is Path else value


def check_args(args: argparse.Namespace) -> None:
    """Every range a flag has, named, before anything is opened."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration {args.duration:g} must be a number of seconds above 0")
    if not 0 <= args.control_port <= 65535:
        raise UsageError(f"--control-port {args.control_port} must be 0 (off) or a port 1..65535")
    if args.sample_rate is not None and args.sample_rate <= 0:
        raise UsageError(f"--sample-rate {args.sample_rate} must be a rate in Hz above 0")
    if args.record is not None:
        from realtime.render.export import check_video_path

        try:
            check_video_path(args.record)
        except (OSError, ValueError) as error:
            raise UsageError(f"--record: {error}") from None


class Outcome:
    """How the show ended, for report.json and the exit status: "finished", "interrupted" (by
    SIGINT/SIGTERM: exit 128 + the signal) or "error" (exit 2, with the message)."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self.error: str | None = None
        self.stop: Callable[[], None] = lambda: None  # the engine's, once there is one

    def interrupt(self, signum: int) -> None:
        self.signal = signum
        self.stop()

    def fail(self, message: str) -> None:
        if self.error is None:
            self.error = message
        self.stop()

    @property
    def ended(self) -> str:
        return "error" if self.error else "interrupted" if self.signal else "finished"

    @property
    def exit_code(self) -> int:
        return 2 if self.error else 128 + self.signal if self.signal else 0


class Interrupted(BaseException):
    """A stop signal while the show was still being set up (nothing was written yet)."""


@dataclass
class Show:
    """The assembled show: the engine and its outputs, ready to run."""

    engine: object
    source: object
    input_label: str
    stage: object
    recorder: object | None
    feed: object | None
    control: object | None
    audio_path: Path | None
    bvh: object | None = None
    capture: object | None = None  # the live audio heard, for --record
    outcome: Outcome = field(default_factory=Outcome)


def open_source(args: argparse.Namespace, scratch: Path):
    from realtime.audio import AudioInputError, FileSource, LiveSource, list_devices
    from realtime.groove import DemoGroove

    choice = args.input
    if choice is None:
        try:
            choice = "live" if list_devices() else "demo"
        except AudioInputError:
            choice = "demo"
    if choice == "live":
        source = LiveSource(device=args.device, sample_rate=args.sample_rate)
        return source, f"live: {source.device_name}", None
    # A headless render of a file has no one watching in real time: it runs as fast as it goes.
    paced = not args.fast and not (args.headless and args.record is not None)
    # Paced, a block is the latency to the first frame; unpaced, bigger blocks batch the analysis
    # (frames are the same at any block size) and match what `realtime.bench`'s replay measures.
    block = 1024 if paced else FileSource.FAST_BLOCK
    if choice == "demo":
        seconds = args.duration or DEMO_SECONDS
        groove = DemoGroove(44100, seconds, args.seed)  # synthesised as it plays: constant memory
        audio_path = None
        if args.record is not None:  # a file ffmpeg can mux into the video
            audio_path = scratch / "demo-groove.wav"
            groove.write_wav(audio_path)
        source = FileSource(audio_path or groove, block_size=block, realtime=paced)
        return source, "demo groove (synthesised)", audio_path
    path = Path(choice)
    source = FileSource(path, block_size=block, realtime=paced, duration=args.duration)
    return source, f"file: {path}", path


def build_show(args: argparse.Namespace, scratch: Path, opened: ExitStack) -> Show:
    """Checks and opens everything (what is opened goes on `opened`, closed if a later check
    fails); the output files come last, so a show that cannot start leaves them as they were."""
    from realtime.dance import DanceRuntime
    from realtime.engine import Engine
    from realtime.mel import MelConfig
    from realtime.osc.control import ControlListener
    from realtime.osc.sender import OscFeed
    from realtime.outputs import OscSink, RecorderSink, StageSink
    from realtime.recorder import AudioCapture, ShowRecorder
    from realtime.render.style import RenderStyle
    from realtime.skeleton import JOINT_NAMES

    if args.fps not in (25, 30, 60) and not 1 <= args.fps <= 240:
        raise UsageError(f"--fps {args.fps} is out of range")
    if args.smoothing is not None and not 0 <= args.smoothing < args.fps / 2:
        raise UsageError(f"--smoothing {args.smoothing:g} must be 0 (off) or a cutoff below "
                         f"{args.fps / 2:g} Hz (half the frame rate)")
    smoothing = True if args.smoothing is None else bool(args.smoothing) and {"min_cutoff_hz": args.smoothing}
    if args.accent is not None and not 0 <= args.accent <= 1:
        raise UsageError(f"--accent {args.accent:g} must be within 0 (off) and 1")
    accent = True if args.accent is None else bool(args.accent) and {"depth": args.accent}
    check_args(args)
    outcome = Outcome()
    recorder = None
    if args.out is not None:  # claimed (locked, checked) now; its files start with the show
        recorder = ShowRecorder(args.out)
        opened.callback(recorder.close)
    source, label, audio_path = open_source(args, scratch)
    opened.callback(source.close)
    needed = 2 * MelConfig.fmax
    if source.sample_rate < needed:
        raise UsageError(f"{label.partition(': ')[2] or label} is sampled at {source.sample_rate} Hz: "
                         f"Choreo needs at least {needed:.0f} Hz (its mel bands reach {MelConfig.fmax:.0f} Hz)")
    runtime = DanceRuntime(args.model, fps=args.fps, mel_config=MelConfig(source.sample_rate, args.fps),
                           joint_names=list(JOINT_NAMES), seed=args.seed, temperature=args.temperature,
                           output_smoothing=smoothing, beat_accent=accent,
                           foot_pin=True if args.foot_pin is None else args.foot_pin,
                           motion=args.motion)
    stage = StageSink(args.fps, RenderStyle().pulse_decay_s, keep_history=args.record is not None)
    sinks: list = [stage]
    targets = [t for t in (args.osc or [DEFAULT_OSC]) if t.lower() != "none"]
    feed = None
    if targets:
        feed = OscFeed(targets, schema=args.osc_schema, orientations=args.osc_orientations)
        opened.callback(feed.close)
        sinks.append(OscSink(feed, runtime.styles))
    if recorder is not None:
        sinks.append(RecorderSink(recorder, outcome.fail))
    link = None
    if args.link or args.link_follow:
        from realtime.link import LinkBeat, LinkError, open_link

        if not getattr(source, "realtime", True):
            raise UsageError("--link and --link-follow need the show at real-time pace (not --fast, "
                             "not a headless --record)")
        try:
            link = LinkBeat(open_link(120.0), follow=args.link_follow, fps=args.fps)
        except LinkError as error:
            raise UsageError(str(error)) from None
        opened.callback(link.close)
    control = None
    if args.control_port:
        control = ControlListener(port=args.control_port, open_to_network=args.control_open)
        opened.callback(control.close)
    capture = None
    if args.record is not None and audio_path is None:  # live: the video gets the audio heard
        capture = AudioCapture(scratch / "captured.wav", source.sample_rate)
        opened.callback(capture.close)
    engine = Engine(source, runtime, fps=args.fps, style=args.style, control=control, link=link, sinks=sinks,
                    audio_sinks=[capture] if capture is not None else None)
    outcome.stop = engine.stop
    bvh = None
    if args.bvh is not None:  # an output file: opened once everything else is
        from realtime.bvh import BvhRig, BvhSink, BvhWriter

        bvh = BvhSink(BvhWriter(args.bvh, BvhRig(runtime.skeleton.lengths), args.fps))
        opened.callback(bvh.close)
        engine.sinks.append(bvh)
    return Show(engine, source, label, stage, recorder, feed, control, audio_path, bvh, capture, outcome)


def report(show: Show, args: argparse.Namespace, wall_s: float) -> dict:
    stats = show.engine.stats
    audio_s = getattr(show.source, "position", None)
    health = show.source.health.as_dict()
    seconds = stats.frames / args.fps
    paced = getattr(show.source, "realtime", True)  # a live show, or a file replayed at its pace
    out = {
        "version": version(), "ended": None, "input": show.input_label, "model": str(args.model),
        "temperature": show.engine.runtime.temperature,
        "output_smoothing": show.engine.runtime.output_smoothing,
        "beat_accent": show.engine.runtime.beat_accent,
        "foot_pin": show.engine.runtime.foot_pin, "motion": show.engine.runtime.motion,
        "clip_switches": getattr(show.engine.runtime.matcher, "switches", None),
        "style": show.engine.style_blend, "style_source": "auto" if show.engine.state.auto else "given",
        "style_timeline": list(stats.style_timeline), "fps": args.fps, "frames": stats.frames,
        "danced_seconds": round(seconds, 2), "beats": stats.beats,
        "tempo_bpm": round(stats.last_bpm, 1), "idle_frames": stats.idle_frames,
        "pace": "real time" if paced else "as fast as it goes", "resets": stats.resets, "songs": stats.songs,
        "tempo_levels": stats.tempo_levels, "tempo_level": "by hand" if show.engine.tracker.tempo.preferred else "auto",
        "sink_errors": stats.sink_errors, "wall_seconds": round(wall_s, 2),
        "realtime_factor": round(seconds / wall_s, 1) if wall_s > 0 else None,
        "input_health": health, "model_recoveries": show.engine.runtime.recoveries,
        "model_stall_kicks": show.engine.runtime.kicks,
        **stats.cost_summary(),
    }
    if paced:  # deadlines and latency exist only where the music plays in real time
        out["deadline_misses"] = stats.deadline_misses
        # Audio-to-output latency inside Choreo: waiting for the frame's last sample is at most one
        # frame; processing adds the frame cost. Measured end to end by `python -m realtime.bench`.
        out["latency_ms_bound"] = round(1000 / args.fps + out["frame_cost_us_p99"] / 1000, 1)
    if audio_s is not None:
        out["captured_samples"] = audio_s
    if show.feed is not None:
        out["osc"] = [{**vars(s), "address": f"{s.address[0]}:{s.address[1]}", "no_listener": s.refusing}
                      for s in show.feed.stats]
    out["beat_clock"] = show.engine.link.report() if show.engine.link is not None else {"drove": "tracker"}
    if show.control is not None:
        out["control"] = {**vars(show.control.stats), "refused": show.engine.state.rejected}
    return json.loads(json.dumps(out, default=str))


def run_show(show: Show, args: argparse.Namespace) -> dict:
    """Runs the show until its audio ends, `--duration`, a stop signal or a fatal output error
    (see Outcome); the result is the report, its "ended" still to be filled in."""
    from realtime.render.window import ShowWindow, WindowError

    limit = args.duration
    if limit is not None and args.input == "live":
        timer = threading.Timer(limit, show.engine.stop)
        timer.daemon = True
        timer.start()
    want_window = args.window or (args.window is None and not args.headless and os.environ.get("DISPLAY"))
    window = None
    if want_window:
        try:
            window = ShowWindow(fullscreen=args.fullscreen, title="Choreo")
        except WindowError as error:
            if args.window:
                raise UsageError(str(error)) from None
            print(f"choreo: no window ({error}); running headless", file=sys.stderr)
    started = time.monotonic()
    if show.recorder is not None:  # the show starts: from here on its files replace any earlier show's
        show.recorder.begin()
        show.recorder.write_report(report(show, args, 0.0))
    flusher = threading.Thread(target=_flush_periodically, args=(show, args, started), daemon=True)
    flusher.start()
    try:
        if window is None:
            show.engine.run()
        else:
            _run_with_window(show, window)
    finally:
        show.engine.stop()
        flusher.join()
        show.source.close()
        if show.engine.link is not None:
            show.engine.link.close()
        if show.capture is not None:
            show.audio_path = show.capture.close()
        if show.bvh is not None:
            show.bvh.close()
        if show.control is not None:
            show.control.close()
    return report(show, args, time.monotonic() - started)


def _flush_periodically(show: Show, args: argparse.Namespace, started: float) -> None:
    """Keeps report.json current during a long show (poses/beats flush themselves)."""
    while show.recorder is not None and not show.engine._stop.wait(1.0):
        try:
            show.recorder.write_report(report(show, args, time.monotonic() - started))
        except (OSError, ValueError, RuntimeError):
            pass


def _run_with_window(show: Show, window) -> None:
    """Engine on its own thread; GL stays on the main thread, drawing at the display rate. The
    performer's keys are control commands (WINDOW_COMMANDS), as over OSC."""
    from realtime.osc.control import ControlCommand
    from realtime.render import DanceScene, SkeletonRenderer

    window.on_key = lambda name: show.engine.command(ControlCommand(*WINDOW_COMMANDS[name]))

    engine_thread = threading.Thread(target=show.engine.run, name="choreo-engine", daemon=True)
    engine_thread.start()
    stage = show.stage
    scene = DanceScene(SkeletonRenderer(window.ctx), stage.timeline, stage.pulse)
    delay = 1.0 / show.engine.fps  # draw one model frame behind, so there is a next frame to blend to

    def draw(size: tuple[int, int]) -> None:
        if not engine_thread.is_alive():
            window.request_close()
        with stage.lock:
            scene.draw(_clock_seconds(show) - delay, size)

    try:
        window.run(draw)
    finally:
        show.engine.stop()
        engine_thread.join(5)
        window.close()


def _clock_seconds(show: Show) -> float:
    """The render clock: the audio sample clock where there is one (live), else the newest frame."""
    position = getattr(show.source, "position", None)
    if position is not None:
        return position / show.source.sample_rate
    return show.stage.latest_time


def record_video(show: Show, args: argparse.Namespace) -> None:
    import numpy as np

    from realtime.render import render_poses

    if not show.stage.all_poses:
        return
    # Frame k is the dance as of its last sample, (k + 1) / fps (live, it shows then): in the
    # video, where image i plays at i / fps, it is image k + 1 (the first image holds frame 0), and
    # a beat that fired in it flashes then, or the dance would run a frame ahead of its sound.
    poses = np.stack(show.stage.all_poses[:1] + show.stage.all_poses)
    beats = [time_s + 1.0 / args.fps for time_s in show.stage.beat_times]
    render_poses(poses, fps=args.fps, pose_fps=args.fps, beats=beats, audio=show.audio_path,
                 out=args.record, progress=sys.stderr.isatty())


def summary(result: dict, args: argparse.Namespace, feed=None) -> str:
    cost = f"frame cost median {result['frame_cost_us_median']} us, p99 {result['frame_cost_us_p99']} us"
    if "deadline_misses" in result:
        pace = (f"  {cost}; deadline misses {result['deadline_misses']}; latency <= "
                f"{result['latency_ms_bound']} ms (one frame + processing)")
    else:
        pace = (f"  replayed as fast as it goes: {result['frames']} frames in {result['wall_seconds']} s, "
                f"{result['realtime_factor']}x real time; {cost}")
    lines = [f"choreo {result['version']}: {result['input']}",
             f"  danced {result['frames']} frames ({result['danced_seconds']} s at {args.fps} fps), "
             f"{result['beats']} beats, tempo {result['tempo_bpm']} BPM", pace,
             f"  input: {result['input_health']['xruns']} xruns, {result['input_health']['dropouts']} dropouts, "
             f"{result['input_health']['nonfinite_samples']} non-finite samples"]
    clock = result["beat_clock"]
    if "link_frames" in clock:
        lines.append(f"  Ableton Link: the {clock['drove']} clock drove the beat ({clock['link_frames']} frames "
                     f"from the session, {clock['tracker_frames']} from the tracker); {clock['peers_max']} "
                     f"other peers at most; session {clock['session_bpm']} BPM")
    if feed is not None:
        lines += [f"  {target.summary_line()}" for target in feed.stats]
    if result.get("video"):
        lines.append(f"  video: {result['video']}")
    if args.bvh is not None:
        lines.append(f"  BVH: {args.bvh} ({result['frames']} frames, centimetres)")
    if args.out is not None:
        lines.append(f"  files: {args.out}/poses.npy, beats.txt, report.json")
    if result["ended"] != "finished":
        lines.append(f"  ended: {result['ended']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Exit status: 0 finished, 2 a fatal error (one `choreo: error:` line), 128 + the signal
    (130 SIGINT, 143 SIGTERM) when stopped; the outputs are flushed and consistent in every case."""
    running: list[Outcome] = []  # the show's outcome once it runs; before that a signal aborts the set-up

    def on_signal(signum: int, _frame: object) -> None:
        if running:
            running[0].interrupt(signum)
        else:
            raise Interrupted(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        return _main(argv, running)
    except Interrupted as stop:
        print("choreo: interrupted", file=sys.stderr)
        return 128 + stop.args[0]
    except ImportError as error:  # a signal during a C extension's import (onnxruntime's) reaches us
        if not isinstance(error.__cause__, Interrupted):  # wrapped: "initialization failed"
            raise
        print("choreo: interrupted", file=sys.stderr)
        return 128 + error.__cause__.args[0]


def _main(argv: list[str] | None, running: list[Outcome]) -> int:
    from realtime.audio import AudioInputError, list_devices
    from realtime.dance import DanceModelError
    from realtime.style import StyleModelError

    try:
        args = parse_args(argv)
        if args.list_devices:
            return list_capture_devices(list_devices())
        bare = not (sys.argv[1:] if argv is None else argv)
        if bare and not os.environ.get("DISPLAY"):
            # The bare demo with no display to show it on renders a video instead.
            args.headless, args.record = True, Path("choreo-demo.mp4")
        with tempfile.TemporaryDirectory(prefix="choreo-") as scratch, ExitStack() as opened:
            show = build_show(args, Path(scratch), opened)
            running.append(show.outcome)
            result = run_show(show, args)
            running.clear()  # from here a signal stops what is left to do at once
            return finish(show, args, result)
    except (UsageError, AudioInputError, DanceModelError, StyleModelError, OSError) as error:
        print(f"choreo: error: {error}", file=sys.stderr)
        return 2
    except ValueError as error:  # bad style blend, OSC target, ...
        print(f"choreo: error: {error}", file=sys.stderr)
        return 2


def finish(show: Show, args: argparse.Namespace, result: dict) -> int:
    """After the dance: the video, the final report, the summary and the exit status."""
    outcome = show.outcome
    if getattr(show.source, "error", None):
        outcome.fail(show.source.error)
    if args.record is not None:
        try:
            record_video(show, args)
            result["video"] = str(args.record)
        except (RuntimeError, OSError, ValueError) as error:
            outcome.fail(f"--record {args.record}: {error}")
        except Interrupted as stop:
            outcome.signal = stop.args[0]
    result["ended"] = outcome.ended
    if outcome.error:
        result["error"] = outcome.error
    if show.recorder is not None:
        try:
            show.recorder.close(result)
        except OSError as error:
            outcome.fail(str(error))
    print(summary(result, args, show.feed))
    if getattr(show.source, "warning", None):
        print(f"choreo: warning: {show.source.warning}", file=sys.stderr)
    if outcome.error:
        print(f"choreo: error: {outcome.error}", file=sys.stderr)
    return outcome.exit_code


def list_capture_devices(devices: list[dict]) -> int:
    """`--list-devices`: one line per capture device, or what to check when there is none."""
    for device in devices:
        print(f"{device['index']:3d}  {device['name']}  ({device['hostapi']}, "
              f"{device['input_channels']} ch, {device['default_samplerate']:.0f} Hz)")
    if not devices:
        print("no audio capture device found: check that the sound card or audio interface is plugged in "
              "and not held by another program (for JACK, that jackd is running); without one, "
              "`choreo` dances to its built-in demo groove")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
