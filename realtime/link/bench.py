"""Choreo against an independent Ableton Link peer, in a private network: prints JSON.

    python -m realtime.link.bench [--scenario follow|lead|both]

The peer is not Choreo's code: another binding of Link (`aalink`) in this process, reading
Choreo's OSC feed with python-osc's parser. Choreo runs as `app.py` on the demo groove, at
real-time pace. Both run inside a private network namespace (`unshare -n`: loopback only, the
multicast range routed to lo), so nothing reaches a real network and no other Link app joins.

- follow: `--link-follow`; the peer sets 120 BPM, then 132; OSC `P/link/follow 0` and `1` switch
  clocks; then the peer leaves. Measured: Choreo's phase and beats against the peer's grid (ms,
  when each OSC frame arrives), the time from the peer's tempo change to Choreo's feed showing
  it, and which clock the report says drove the show.
- lead: `--link`; the peer joins at 90 BPM; measured: the session tempo the peer reads against
  the tempo in Choreo's feed, and Choreo's phase against the session grid.

Offsets are Choreo minus the session grid: positive = Choreo later. A frame arrives when the
kernel stamps its datagram on the peer's socket (so the peer's own scheduling is not counted);
an offset includes Choreo's scheduling and the loopback hop.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
_IN_NAMESPACE = "CHOREO_LINK_PRIVATE_NET"
FPS = 25


def private_network_problem() -> str | None:
    """None if `unshare -n` can give us a private network here, else why not (one line)."""
    try:
        done = subprocess.run(["unshare", "-n", "ip", "link", "set", "lo", "up"], capture_output=True,
                              text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as error:
        return f"unshare -n is not available: {error}"
    if done.returncode:
        return f"no private network namespace here (unshare -n ip link set lo up: {done.stderr.strip()})"
    return None


def in_private_network(argv: list[str]) -> list[str]:
    """The command line that runs argv in a new network namespace with only lo (multicast on lo)."""
    setup = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec \"$@\""
    return ["unshare", "-n", "sh", "-c", setup, "sh", *argv]


@dataclass
class Heard:
    """One OSC message from Choreo as the peer got it, with the peer's session at that moment."""

    t: float          # peer's monotonic seconds when the datagram arrived
    address: str
    args: tuple
    beat: float       # the peer's session beat when the datagram arrived
    tempo: float      # the peer's session tempo then
    waited: float     # seconds from the arrival to this process reading it (not in the offsets)


# Linux: the kernel stamps each datagram as it arrives (CLOCK_REALTIME, a struct timespec); the
# socket module does not name these.
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")


@dataclass
class Peer:
    """The independent Link peer (aalink) with an OSC port that hears Choreo's feed.

    A datagram's moment is the kernel's arrival stamp, not when this process got round to it:
    on a busy machine the peer's own thread wakes late too, and that is not Choreo's offset. The
    session beat then is the beat read on receipt less the tempo times that wait."""

    tempo: float
    heard: list[Heard] = field(default_factory=list)

    async def start(self) -> int:
        import aalink

        self.link = aalink.Link(self.tempo)
        self.link.quantum = 4
        self.link.enabled = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind(("127.0.0.1", 0))
        threading.Thread(target=self._listen, daemon=True).start()
        return self.sock.getsockname()[1]

    def _listen(self) -> None:
        from pythonosc.osc_packet import OscPacket

        while True:
            data, ancillary, _, _ = self.sock.recvmsg(65536, socket.CMSG_SPACE(_TIMESPEC.size))
            beat, tempo, now, mono = float(self.link.beat), float(self.link.tempo), time.time(), time.monotonic()
            waited = 0.0
            for level, kind, value in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    seconds, nanoseconds = _TIMESPEC.unpack(value[:_TIMESPEC.size])
                    waited = max(0.0, now - (seconds + nanoseconds * 1e-9))
            for timed in OscPacket(data).messages:
                message = timed.message
                self.heard.append(Heard(mono - waited, message.address, tuple(message.params),
                                        beat - waited * tempo / 60.0, tempo, waited))

    def since(self, address: str, start: float, end: float) -> list[Heard]:
        return [h for h in self.heard if h.address == address and start <= h.t < end]


def _wrap(beats: np.ndarray) -> np.ndarray:
    return (beats + 0.5) % 1.0 - 0.5


def grid_offsets(peer: Peer, start: float, end: float) -> dict:
    """Choreo's phase (every frame) and beats against the peer's grid over [start, end), ms."""
    phases = peer.since("/choreo/phase", start, end)
    beats = peer.since("/choreo/beat", start, end)
    out: dict = {"frames": len(phases), "beats": len(beats)}
    if phases:
        ms_per_beat = 60000.0 / np.array([h.tempo for h in phases])
        offset = _wrap(np.array([h.beat for h in phases]) - np.array([h.args[0] for h in phases])) * ms_per_beat
        out.update(phase_offset_ms_median=round(float(np.median(offset)), 1),
                   phase_offset_ms_p95_abs=round(float(np.percentile(np.abs(offset), 95)), 1))
    if beats:
        ms_per_beat = 60000.0 / np.array([h.tempo for h in beats])
        offset = _wrap(np.array([h.beat for h in beats])) * ms_per_beat
        out.update(beat_offset_ms_median=round(float(np.median(offset)), 1),
                   beat_offset_ms_max_abs=round(float(np.abs(offset).max()), 1))
    if phases:
        out["peer_read_wait_ms_max"] = round(1000 * max(h.waited for h in phases), 1)
    tempos = [h.args[0] for h in peer.since("/choreo/tempo", start, end)]
    if tempos:
        out["choreo_bpm_median"] = round(float(np.median(tempos)), 2)
        out["session_bpm_median"] = round(float(np.median([h.tempo for h in phases or beats])), 2)
    return out


def largest_phase_jump(peer: Peer, start: float, end: float) -> float | None:
    """The largest step of Choreo's beat position between frames beyond what its tempo explains
    (beats): a clock switch that glides keeps this small."""
    phases = [(h.t, h.args[0]) for h in peer.since("/choreo/phase", start, end)]
    tempos = [h.args[0] for h in peer.since("/choreo/tempo", start, end)]
    if len(phases) < 2 or len(tempos) != len(phases):
        return None
    t, phase = np.array(phases).T
    expected = np.diff(t) * np.array(tempos[1:]) / 60.0
    return round(float(np.abs(_wrap(np.diff(phase) - expected)).max()), 3)


def _app(port: int, out_dir: Path, seconds: float, *flags: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "app.py", "--input", "demo", "--duration", str(seconds),
                             "--headless", "--osc", f"127.0.0.1:{port}", "--out", str(out_dir), *flags],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


async def _first_frame(peer: Peer, app: subprocess.Popen, timeout: float = 60.0) -> float:
    began = time.monotonic()
    while not peer.heard:
        if app.poll() is not None or time.monotonic() - began > timeout:
            raise RuntimeError(f"Choreo sent no frame: {app.communicate()[1].strip()[-400:]}")
        await asyncio.sleep(0.01)
    return peer.heard[0].t


async def _until(t: float) -> None:
    await asyncio.sleep(max(0.0, t - time.monotonic()))


async def _finish(app: subprocess.Popen, out_dir: Path) -> dict:
    while app.poll() is None:
        await asyncio.sleep(0.1)
    _, err = app.communicate()
    if app.returncode:
        raise RuntimeError(f"Choreo failed: {err.strip()[-400:]}")
    return json.loads((out_dir / "report.json").read_text())


async def follow() -> dict:
    """--link-follow against a peer at 120 then 132 BPM; OSC switch off/on; the peer leaves."""
    from pythonosc.udp_client import SimpleUDPClient

    peer = Peer(120.0)
    port = await peer.start()
    control = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        app = _app(port, Path(tmp), 30.0, "--link-follow", "--control-port", str(control))
        t0 = await _first_frame(peer, app)
        await _until(t0 + 8.0)
        changed = time.monotonic()
        peer.link.tempo = 132.0
        await _until(t0 + 14.0)
        switch = SimpleUDPClient("127.0.0.1", control)
        switched = [time.monotonic()]
        switch.send_message("/choreo/link/follow", 0)
        await _until(t0 + 19.0)
        switched.append(time.monotonic())
        switch.send_message("/choreo/link/follow", 1)
        await _until(t0 + 23.0)
        left = time.monotonic()
        peer.link.enabled = False
        report = await _finish(app, Path(tmp))
    tempos = [(h.t, h.args[0]) for h in peer.since("/choreo/tempo", changed, changed + 6.0)]
    first = next((t for t, bpm in tempos if abs(bpm - 120.0) > 0.1), None)
    settled = next((t for t, bpm in tempos if abs(bpm - 132.0) <= 1.32), None)
    return {
        "at_120_bpm": grid_offsets(peer, t0 + 3.0, t0 + 8.0),
        "at_132_bpm": grid_offsets(peer, t0 + 11.0, t0 + 14.0),
        "switched_off": grid_offsets(peer, t0 + 17.0, t0 + 19.0),
        "switched_on": grid_offsets(peer, t0 + 21.0, t0 + 23.0),
        "peer_gone_choreo_bpm": grid_offsets(peer, left + 3.0, left + 6.0).get("choreo_bpm_median"),
        "tempo_change_first_seen_ms": None if first is None else round(1000 * (first - changed), 1),
        "tempo_change_within_1pct_ms": None if settled is None else round(1000 * (settled - changed), 1),
        "switch_phase_jump_beats_max": max((largest_phase_jump(peer, t, t + 2.0) or 0.0) for t in switched),
        "report_beat_clock": report["beat_clock"],
    }


async def lead() -> dict:
    """--link: a peer joins at 90 BPM; Choreo sets the session to the tempo and beats it hears."""
    peer = Peer(90.0)
    port = await peer.start()
    with tempfile.TemporaryDirectory() as tmp:
        app = _app(port, Path(tmp), 16.0, "--link", "--control-port", "0")
        t0 = await _first_frame(peer, app)
        report = await _finish(app, Path(tmp))
    window = [h for h in peer.since("/choreo/tempo", t0 + 5.0, t0 + 15.0) if h.args[0] > 0]
    choreo = np.array([h.args[0] for h in window])
    session = np.array([h.tempo for h in window])
    error = np.abs(session - choreo) / choreo * 100  # at the same frame
    # Link needs a moment to carry a change to the other peer: the error against Choreo's tempo
    # of this frame or the one before.
    lagged = np.minimum(error[1:], np.abs(session[1:] - choreo[:-1]) / choreo[:-1] * 100)
    return {"frames": len(window),
            "session_vs_choreo_tempo_pct_median": round(float(np.median(error)), 3) if len(error) else None,
            "session_vs_choreo_tempo_pct_max": round(float(error.max()), 3) if len(error) else None,
            "frames_over_1pct": int((error > 1.0).sum()),
            "session_vs_choreo_tempo_pct_max_within_a_frame": round(float(lagged.max()), 3) if len(lagged) else None,
            "grid": grid_offsets(peer, t0 + 5.0, t0 + 15.0),
            "report_beat_clock": report["beat_clock"]}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m realtime.link.bench", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", choices=["follow", "lead", "both"], default="both")
    args = parser.parse_args(argv)
    if os.environ.get(_IN_NAMESPACE) != "1":
        problem = private_network_problem()
        if problem:
            print(f"realtime.link.bench: {problem}", file=sys.stderr)
            return 2
        command = in_private_network([sys.executable, "-m", "realtime.link.bench", "--scenario", args.scenario])
        return subprocess.run(command, cwd=REPO, env={**os.environ, _IN_NAMESPACE: "1"}).returncode
    result = {"command": f"python -m realtime.link.bench --scenario {args.scenario}", "fps": FPS}
    if args.scenario in ("follow", "both"):
        result["follow"] = asyncio.run(follow())
    if args.scenario in ("lead", "both"):
        result["lead"] = asyncio.run(lead())
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
