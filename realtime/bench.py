"""`python -m realtime.bench [--quick]`: every speed figure of the live chain, as one JSON object.

Each stage owns its benchmark (`realtime/<stage>/bench.py` or `frontend_bench.py`); this runs them
all pinned to one CPU core, with the machine and package versions they ran on.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from importlib import metadata
from typing import Callable

HEADLINE = ("frame_cost_us_median", "frame_cost_us_p99", "audio_to_osc_latency_ms_median",
            "audio_to_osc_latency_ms_p99", "replay_realtime_factor", "rss_mb", "deadline_misses")
PACKAGES = ("numpy", "onnxruntime", "aubio-ledfx", "moderngl", "sounddevice", "python-osc", "glfw")


def machine() -> dict:
    """Where the figures were measured."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as info:
            cpu = next(line.split(":", 1)[1].strip() for line in info if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"cpu": cpu, "cores_available": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "versions": versions,
            "load_average_1m": os.getloadavg()[0], "measured_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def suites() -> dict[str, Callable[[bool], dict]]:
    from realtime import frontend_bench, show_bench
    from realtime.beats import bench as beats_bench
    from realtime.dance import bench as dance_bench
    from realtime.osc import bench as osc_bench
    from realtime.render import bench as render_bench

    return {"frontend": frontend_bench.run, "beats": beats_bench.run, "dance": dance_bench.run,
            "osc": osc_bench.run, "render": render_bench.run, "show": show_bench.run}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (about a minute in all)")
    parser.add_argument("--only", action="append", help="run only these suites (repeatable)")
    parser.add_argument("--soak-minutes", type=float, default=0.0,
                        help="also soak the live show this long at real-time pace (10 routinely, 60 for a release)")
    args = parser.parse_args(argv)
    available = suites()
    chosen = args.only or list(available)
    unknown = [name for name in chosen if name not in available]
    if unknown:
        print(f"error: unknown suite(s) {', '.join(unknown)}; choose from {', '.join(available)}",
              file=sys.stderr)
        return 2
    result: dict = {"machine": machine(), "quick": args.quick}
    everything = os.sched_getaffinity(0)
    for name in chosen:
        started = time.perf_counter()
        if name == "show":  # pins its own engine thread; jackd and the capture process run free
            result[name] = available[name](args.quick, args.soak_minutes)
        elif name == "render":  # llvmpipe rasterises on every core, as it does in the show
            result[name] = available[name](args.quick)
        else:
            os.sched_setaffinity(0, {min(everything)})  # one core, as the show's engine gets
            result[name] = available[name](args.quick)
            os.sched_setaffinity(0, everything)
        result[name]["suite_seconds"] = round(time.perf_counter() - started, 1)
    show = result.get("show", {})
    for key in HEADLINE:  # the figures a performer asks about, at the top level
        if key in show:
            result[key] = show[key]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
