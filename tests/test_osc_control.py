"""The control listener: validation, fuzzing, flooding, merged state."""
from __future__ import annotations

import itertools
import socket
import struct
import time

import numpy as np
import pytest
from pythonosc.udp_client import SimpleUDPClient

from realtime.osc.codec import encode_bundle, encode_message, osc_string
from realtime.osc.control import ControlCommand, ControlListener, ControlState
from realtime.osc.schema import STYLES


def sender() -> socket.socket:
    return socket.socket(socket.AF_INET, socket.SOCK_DGRAM)


def drain(listener: ControlListener, polls: int = 50) -> list[ControlCommand]:
    commands: list[ControlCommand] = []
    for _ in range(polls):
        commands.extend(listener.poll())
    return commands


def send_in_batches(listener: ControlListener, datagrams: list[bytes], batch: int = 40) -> list[ControlCommand]:
    """Send a few at a time and poll, so the kernel buffer never overflows (every datagram is judged)."""
    commands: list[ControlCommand] = []
    with sender() as out:
        for start in range(0, len(datagrams), batch):
            for datagram in datagrams[start:start + batch]:
                out.sendto(datagram, listener.address)
            time.sleep(0.002)
            commands.extend(drain(listener, 3))
    return commands


def wrong_type_tag_messages() -> list[bytes]:
    """For every control address, argument lists whose type tags it must refuse."""
    addresses = {"/choreo/style": "s", "/choreo/style/rumba": "n", "/choreo/style/weights": "nnnn",
                 "/choreo/energy": "n", "/choreo/hold": "b", "/choreo/seed": "i", "/choreo/reset": "r", "/choreo/song": "r",
                 "/choreo/tempo/double": "r", "/choreo/tempo/half": "r"}
    samples = {"i": 1, "f": 0.5, "s": "tango"}
    messages = []
    for address, accepted in addresses.items():
        for tags in ["", "i", "f", "s", "T", "N", "ii", "fs", "ffff", "fff", "fffff", "sfff", "ss"]:
            ok = {"s": tags == "s", "n": tags in ("i", "f"), "nnnn": tags == "ffff", "b": tags in ("i", "f", "T"),
                  "i": tags in ("i", "f"), "r": tags in ("", "i", "f", "T")}[accepted]
            if ok:
                continue
            args = [samples.get(tag) for tag in tags if tag in samples]
            messages.append(encode_message(address, tags, args))
    return messages


def test_fuzz_random_bytes_and_wrong_type_tags_apply_nothing() -> None:
    rng = np.random.default_rng(11)
    valid = [encode_message("/choreo/energy", "f", (1.5,)), encode_message("/choreo/style", "s", ("rumba",)),
             encode_message("/choreo/style/weights", "ffff", (0.1, 0.2, 0.3, 0.4)),
             encode_bundle(1, [encode_message("/choreo/seed", "i", (5,))])]
    junk: list[bytes] = []
    for _ in range(600):  # random bytes, any length up to an MTU
        junk.append(rng.integers(0, 256, size=int(rng.integers(1, 1400)), dtype=np.uint8).tobytes())
    for message in valid:  # every truncation of a valid message
        junk.extend(message[:cut] for cut in range(1, len(message)))
    for message in valid:  # valid messages with a corrupted type tag character
        comma = message.index(b",")
        for bad_tag in b"xZ\x00\xff?":
            junk.append(message[:comma + 1] + bytes([bad_tag]) + message[comma + 2:])
    junk.extend(wrong_type_tag_messages())
    junk.append(encode_message("/choreo/energy", "f", (float("nan"),)))
    junk.append(encode_message("/choreo/energy", "f", (float("inf"),)))
    junk.append(b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", -4) + b"/x\x00\x00")
    nested = encode_message("/choreo/hold", "T")
    for _ in range(10):
        nested = encode_bundle(1, [nested])
    junk.append(nested)  # nested deeper than allowed
    junk.append(b"/choreo/energy\x00\x00,f\x00\x00" + b"\x00" * 5000)  # larger than any control message
    with ControlListener(port=0) as listener:
        commands = send_in_batches(listener, junk)
        stats = listener.stats
        state = ControlState()
        state.update(commands)
        assert commands == []
        assert state == ControlState()
        assert stats.datagrams == len(junk)
        assert stats.malformed + stats.unknown + stats.invalid == len(junk)
        assert stats.malformed > 600 and stats.invalid > 50 and stats.rate_limited == 0
        with sender() as out:  # still alive and listening afterwards
            for message in valid:
                out.sendto(message, listener.address)
        time.sleep(0.02)
        assert [c.kind for c in drain(listener, 2)] == ["energy", "style", "style_weights", "seed"]


def test_random_payloads_after_real_addresses_never_yield_out_of_range_commands() -> None:
    rng = np.random.default_rng(12)
    addresses = [b"/choreo/energy", b"/choreo/style", b"/choreo/style/tango", b"/choreo/style/weights",
                 b"/choreo/hold", b"/choreo/seed", b"/choreo/reset", b"/choreo/song",
                 b"/choreo/tempo/half"]
    datagrams = []
    for address, tags in itertools.product(addresses, ["f", "i", "ffff", "s", "T", "d"]):
        for _ in range(6):
            payload = rng.integers(0, 256, size=4 * int(rng.integers(0, 8)), dtype=np.uint8).tobytes()
            datagrams.append(osc_string(address) + osc_string("," + tags) + payload)
    with ControlListener(port=0) as listener:
        commands = send_in_batches(listener, datagrams)
        assert listener.stats.datagrams == len(datagrams)
        stats = listener.stats
        judged = stats.accepted + stats.released + stats.malformed + stats.unknown + stats.invalid
        assert judged == len(datagrams)
    for command in commands:  # whatever got through is within the documented ranges
        if command.kind == "energy":
            assert 0.0 <= command.value <= 2.0
        elif command.kind == "style_weight":
            assert command.value[0] == "tango" and 0.0 <= command.value[1] <= 1.0
        elif command.kind == "style_weights":
            assert len(command.value) == 4 and all(0.0 <= w <= 1.0 for w in command.value) and sum(command.value) > 0
        elif command.kind == "seed":
            assert isinstance(command.value, int) and 0 <= command.value < 2**31
        elif command.kind == "hold":
            assert isinstance(command.value, bool)
        elif command.kind == "tempo_level":
            assert command.value == 0.5
        else:
            assert command.kind in ("reset", "song", "style") and (command.kind != "style" or command.value in STYLES)


def test_flood_is_bounded_per_poll_and_every_datagram_accounted_for() -> None:
    flood = encode_message("/choreo/energy", "f", (0.5,))
    sent = 5000
    with ControlListener(port=0, max_datagrams_per_poll=100, max_commands_per_poll=20) as listener, sender() as out:
        for _ in range(sent):
            out.sendto(flood, listener.address)
        first = listener.poll()
        assert len(first) == 20  # the rate limit
        assert listener.stats.datagrams == 100  # the per-poll read bound
        assert listener.stats.rate_limited == 80
        drain(listener)
        out.sendto(encode_message("/choreo/hold", "i", (1,)), listener.address)  # a real command after the flood
        time.sleep(0.02)
        assert listener.poll() == [ControlCommand("hold", True)]
        stats = listener.stats
        # what the kernel could not queue, it counted; everything else we read and judged
        assert stats.kernel_dropped > 0
        assert stats.datagrams + stats.kernel_dropped == sent + 1
        assert stats.accepted + stats.rate_limited == stats.datagrams


def test_a_huge_bundle_is_cut_at_the_per_poll_budget() -> None:
    message = encode_message("/choreo/seed", "i", (9,))
    bundle = encode_bundle(1, [message] * 100)  # 100 commands in one datagram
    with ControlListener(port=0, max_commands_per_poll=16) as listener, sender() as out:
        out.sendto(bundle, listener.address)
        time.sleep(0.02)
        assert listener.poll() == [ControlCommand("seed", 9)] * 16
        assert listener.stats.rate_limited == 84


def test_python_osc_client_and_merged_state() -> None:
    with ControlListener(port=0, prefix="/show/dancer") as listener:
        client = SimpleUDPClient(*listener.address)
        client.send_message("/show/dancer/style", "waltz")
        client.send_message("/show/dancer/style/tango", 0.5)
        client.send_message("/show/dancer/style/waltz", 0.0)
        client.send_message("/show/dancer/style/tango", 0.0)  # would zero every weight: refused
        client.send_message("/show/dancer/energy", 0.25)
        client.send_message("/show/dancer/hold", 1)
        client.send_message("/show/dancer/reset", [])
        client.send_message("/show/dancer/reset", 0)  # a button's release: no second reset
        client.send_message("/show/dancer/song", True)
        client.send_message("/show/dancer/song", 0.0)  # released: no second cue
        client.send_message("/show/dancer/tempo/double", [])
        client.send_message("/show/dancer/tempo/half", False)  # released
        client.send_message("/show/dancer/tempo/half", 1)
        client.send_message("/show/dancer/tempo/auto", "any")
        client.send_message("/show/dancer/seed", 77)
        client.send_message("/choreo/energy", 2.0)  # another prefix: unknown here
        time.sleep(0.05)
        state = ControlState()
        state.update(listener.poll())
        assert state.weights == {"cha-cha": 0.0, "rumba": 0.0, "tango": 0.5, "waltz": 0.0}
        assert state.blend["tango"] == 1.0 and state.style == "tango" and state.rejected == 1
        assert (state.energy, state.hold, state.resets, state.songs, state.seed) == (0.25, True, 1, 1, 77)
        assert listener.stats.unknown == 1 and listener.stats.released == 3
        assert state.tempo_requests == [None, 2.0, 0.5, None]  # (the song cue hands the level back)
        state.update([ControlCommand("style_weights", (0.0, 1.0, 1.0, 2.0))])
        assert state.blend == {"cha-cha": 0.0, "rumba": 0.25, "tango": 0.25, "waltz": 0.5}
        assert state.style == "waltz"


def test_binds_loopback_unless_opened_and_reports_a_busy_port() -> None:
    with ControlListener(port=0) as local:
        assert local.address[0] == "127.0.0.1"
        with pytest.raises(OSError, match=f"cannot listen for OSC control on 127.0.0.1:{local.address[1]}"):
            ControlListener(port=local.address[1])
    with ControlListener(port=0, open_to_network=True) as open_listener:
        assert open_listener.address[0] == "0.0.0.0"


def test_reset_discards_waiting_datagrams_and_counters() -> None:
    with ControlListener(port=0) as listener, sender() as out:
        out.sendto(encode_message("/choreo/hold", "T"), listener.address)
        out.sendto(b"garbage!", listener.address)
        time.sleep(0.02)
        listener.reset()
        assert listener.poll() == [] and listener.stats.datagrams == 0
