"""ControlListener: OSC control input (style, energy, hold, reset, seed, Link follow), validated and bounded.

No thread: the engine calls `poll()` once per frame and gets the validated commands that arrived
since. That keeps the cost on the engine's own schedule and bounded per frame whatever arrives:
at most `max_datagrams_per_poll` datagrams are read and at most `max_commands_per_poll` messages
decoded; datagrams read beyond that are discarded (counted `rate_limited`). What is not read waits
in the kernel socket buffer, which is the bounded queue (`receive_buffer_bytes`); what overflows it
the kernel drops, and Linux tells us how many with each datagram it does deliver (SO_RXQ_OVFL →
`kernel_dropped`, current as of the last datagram read). Anything that is
not valid OSC, not one of `CONTROL_ADDRESSES`, has the wrong type tags or is out of range is
counted and ignored — never raised, never applied.
"""
from __future__ import annotations

import math
import socket
import struct
import sys
from dataclasses import dataclass, field
from typing import Literal

from realtime.osc.codec import OscDecodeError, OscMessage, decode_packet
from realtime.osc.schema import DEFAULT_PREFIX, STYLES

_SO_RXQ_OVFL = 40  # linux/asm-generic/socket.h; Python's socket module does not export it
_MAX_DATAGRAM = 4096
_NUMERIC_TAGS = "ifdh"
_SEED_MAX = 2**31 - 1

CommandKind = Literal["style", "style_weight", "style_weights", "style_auto", "energy", "hold", "reset", "song",
                      "tempo_level", "seed", "link_follow"]


@dataclass(frozen=True)
class ControlCommand:
    """One validated command. `value` by kind: style → name; style_weight → (name, weight);
    style_weights → 4 floats; style_auto → None; energy → float; hold → bool; reset → None;
    song → None; tempo_level → 2.0, 0.5 or None (auto); seed → int; link_follow → bool."""

    kind: CommandKind
    value: object = None


@dataclass
class ControlStats:
    datagrams: int = 0        # datagrams read from the socket
    accepted: int = 0         # commands handed to the engine
    released: int = 0         # a button's release (0 / F to a button address): valid, nothing to do
    malformed: int = 0        # not OSC (bad bytes, truncated, oversized)
    unknown: int = 0          # valid OSC, address not in the control table
    invalid: int = 0          # known address, wrong type tags or out of range
    rate_limited: int = 0     # read but discarded: over this frame's budget
    kernel_dropped: int = 0   # dropped by the kernel, socket buffer full (Linux; as of the last datagram)


def normalise_style(name: str) -> str | None:
    """'Cha-Cha', 'chacha', 'cha_cha' → 'cha-cha'; None if not a style."""
    key = name.strip().lower().replace("_", "").replace("-", "").replace(" ", "")
    for style in STYLES:
        if style.replace("-", "") == key:
            return style
    return None


def _number(message: OscMessage, low: float, high: float) -> float | None:
    """The single numeric argument if it lies in [low, high], else None."""
    if len(message.args) != 1 or message.type_tags not in tuple(_NUMERIC_TAGS):
        return None
    value = float(message.args[0])
    return value if math.isfinite(value) and low <= value <= high else None


def _switch(message: OscMessage) -> bool | None:
    """A toggle: T/F, or one number 0..1 (≥ 0.5 is on), as TouchDesigner and Resolume send."""
    if message.type_tags in ("T", "F"):
        return message.type_tags == "T"
    value = _number(message, 0.0, 1.0)
    return None if value is None else value >= 0.5


class ControlListener:
    """UDP OSC control port. Default loopback only; `open_to_network=True` binds 0.0.0.0."""

    def __init__(self, port: int = 9001, prefix: str = DEFAULT_PREFIX, open_to_network: bool = False,
                 max_datagrams_per_poll: int = 256, max_commands_per_poll: int = 64,
                 receive_buffer_bytes: int = 65536) -> None:
        self.prefix = prefix.rstrip("/")
        self.max_datagrams_per_poll = max_datagrams_per_poll
        self.max_commands_per_poll = max_commands_per_poll
        host = "0.0.0.0" if open_to_network else "127.0.0.1"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        self._count_kernel_drops = sys.platform.startswith("linux")
        if self._count_kernel_drops:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        try:
            self._sock.bind((host, port))
        except OSError as error:
            self._sock.close()
            raise OSError(f"cannot listen for OSC control on {host}:{port}: {error.strerror}") from None
        self._sock.setblocking(False)
        self.address: tuple[str, int] = self._sock.getsockname()
        self.stats = ControlStats()

    def poll(self) -> list[ControlCommand]:
        """Validated commands received since the last call, in arrival order (bounded work)."""
        commands: list[ControlCommand] = []
        budget = self.max_commands_per_poll
        for _ in range(self.max_datagrams_per_poll):
            try:
                data, ancillary, flags, _ = self._sock.recvmsg(_MAX_DATAGRAM, socket.CMSG_SPACE(4))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. an ICMP error queued on the socket; nothing to read
                continue
            self.stats.datagrams += 1
            self._note_kernel_drops(ancillary)
            if budget <= 0:
                self.stats.rate_limited += 1
                continue
            if flags & socket.MSG_TRUNC:
                self.stats.malformed += 1
                budget -= 1
                continue
            try:
                messages = decode_packet(data)
            except OscDecodeError:
                self.stats.malformed += 1
                budget -= 1
                continue
            if not messages:  # an empty bundle: legal OSC, but nothing we know
                self.stats.unknown += 1
            for message in messages:
                if budget <= 0:
                    self.stats.rate_limited += 1
                    continue
                budget -= 1
                command = self._validate(message)
                if command is not None:
                    commands.append(command)
        self.stats.accepted += len(commands)
        return commands

    def _note_kernel_drops(self, ancillary: list[tuple[int, int, bytes]]) -> None:
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(payload) >= 4:
                self.stats.kernel_dropped = struct.unpack("=I", payload[:4])[0]

    def _validate(self, message: OscMessage) -> ControlCommand | None:
        """The command a message means, or None (counted unknown/invalid) — see CONTROL_ADDRESSES."""
        head = self.prefix + "/"
        if not message.address.startswith(head):
            self.stats.unknown += 1
            return None
        path = message.address[len(head):]
        if path == "style":
            style = normalise_style(message.args[0]) if message.type_tags == "s" else None
            return self._valid(style is not None, "style", style)
        if path == "style/auto":  # any argument (a button sends one, a script may send none)
            return ControlCommand("style_auto")
        if path.startswith("style/") and path != "style/weights":
            style = normalise_style(path[len("style/"):])
            if style is None:
                self.stats.unknown += 1
                return None
            weight = _number(message, 0.0, 1.0)
            return self._valid(weight is not None, "style_weight", (style, weight))
        if path == "style/weights":
            ok = len(message.type_tags) == len(STYLES) and all(tag in _NUMERIC_TAGS for tag in message.type_tags)
            weights = tuple(float(v) for v in message.args) if ok else ()
            ok = ok and all(math.isfinite(w) and 0.0 <= w <= 1.0 for w in weights) and sum(weights) > 0
            return self._valid(ok, "style_weights", weights)
        if path == "energy":
            energy = _number(message, 0.0, 2.0)
            return self._valid(energy is not None, "energy", energy)
        if path == "hold":
            hold = _switch(message)
            return self._valid(hold is not None, "hold", hold)
        if path == "tempo/auto":  # any argument, as style/auto
            return ControlCommand("tempo_level", None)
        if path in ("reset", "song", "tempo/double", "tempo/half"):  # buttons
            press = True if not message.type_tags else _switch(message)
            if press is False:  # a button's release (0 / F): valid, nothing to do
                self.stats.released += 1
                return None
            if path.startswith("tempo/"):
                return self._valid(press is not None, "tempo_level", 2.0 if path == "tempo/double" else 0.5)
            return self._valid(press is not None, path, None)
        if path == "seed":
            seed = _number(message, 0, _SEED_MAX)
            ok = seed is not None and seed == int(seed)
            return self._valid(ok, "seed", int(seed) if ok else None)
        if path == "link/follow":
            follow = _switch(message)
            return self._valid(follow is not None, "link_follow", follow)
        self.stats.unknown += 1
        return None

    def _valid(self, ok: bool, kind: CommandKind, value: object) -> ControlCommand | None:
        if not ok:
            self.stats.invalid += 1
            return None
        return ControlCommand(kind, value)

    def reset(self) -> None:
        """Discard what is waiting in the socket and zero the counters."""
        while True:
            try:
                self._sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
        self.stats = ControlStats()

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> ControlListener:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class ControlState:
    """The merged effect of all commands so far: what the engine reads each frame.

    `weights` are the raw per-style values as last sent (so a slider per style keeps its own
    position); `blend` is the same normalised to sum 1. `auto`: the style recogniser picks the
    blend instead; any style command ends that, `style_auto` brings it back.
    """

    weights: dict[str, float] = field(default_factory=lambda: {style: 1.0 for style in STYLES})
    energy: float = 1.0
    hold: bool = False
    seed: int = 0
    resets: int = 0           # number of reset commands seen; the engine resets when it changes
    songs: int = 0            # number of new-song cues seen; the style recogniser listens afresh when it changes
    # tempo levels asked for, in order (2.0, 0.5 or None = the tracker's own): the engine takes them
    tempo_requests: list[float | None] = field(default_factory=list)
    link_follow: bool = False  # dance to the Ableton Link session's beat (when Link is on)
    auto: bool = False         # the music picks the style (the engine's recogniser)
    rejected: int = 0         # refused: style weights all 0, auto with no style model, a tempo level out of range or before a lock

    @property
    def blend(self) -> dict[str, float]:
        total = sum(self.weights.values())
        return {style: weight / total for style, weight in self.weights.items()}

    @property
    def style(self) -> str:
        """The dominant style (first in STYLES order on ties)."""
        return max(STYLES, key=lambda style: self.weights[style])

    def update(self, commands: list[ControlCommand]) -> None:
        """Apply commands in order (the last one of each kind wins)."""
        for command in commands:
            if command.kind == "style":
                self.weights = {style: float(style == command.value) for style in STYLES}
                self.auto = False
            elif command.kind == "style_weight":
                name, weight = command.value
                self._set_weights({**self.weights, name: weight})
            elif command.kind == "style_weights":
                self._set_weights(dict(zip(STYLES, command.value)))
            elif command.kind == "style_auto":
                self.auto = True
            elif command.kind == "energy":
                self.energy = float(command.value)
            elif command.kind == "hold":
                self.hold = bool(command.value)
            elif command.kind == "seed":
                self.seed = int(command.value)
            elif command.kind == "reset":
                self.resets += 1
            elif command.kind == "song":  # (and a tempo level set by hand was for the song before)
                self.songs += 1
                self.tempo_requests.append(None)
            elif command.kind == "tempo_level":
                self.tempo_requests.append(command.value)
            elif command.kind == "link_follow":
                self.link_follow = bool(command.value)

    def _set_weights(self, weights: dict[str, float]) -> None:
        if sum(weights.values()) <= 0:
            self.rejected += 1
            return
        self.weights = weights
        self.auto = False
