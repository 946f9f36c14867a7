"""Fuzzing every decoder through its real entry point (issue 5, item 4).

* MAVLink: bytes into ``MavlinkAutopilot.receive_bytes`` (what the UDP protocol's
  ``datagram_received`` and the serial/TCP readers call), as datagrams and as a byte
  stream: random bytes, and valid MAVLink 2 frames of every handled message (fields drawn
  over their whole type, NaN and inf included) mutated by bit flips, truncation, inserted
  and deleted bytes, rewritten message ids, broken CRCs, splices of several frames with
  garbage between them, and signed frames on a signing link. One more test sends mutated
  datagrams over a real loopback UDP socket.
* CAN: frames (standard and extended ids, remote, error and FD frames, any length) into
  ``CanJointActuators._on_frame`` and ``CanForceSensor._on_frame`` (the callbacks the
  ``CanLink`` Notifier calls), and a batch over a real python-can virtual bus; the pure
  codecs (``decode_reply``, ``decode_command``, ``special_frame``, ``decode_frame``,
  ``parse_command``) on any bytes.

Properties: nothing raises out of a receive path; no input takes longer than ``HANG_S``;
the decoded state stays finite and within the codec's ranges; a frame addressed to the
device is either used or counted in its ``health()``, and a frame for someone else changes
nothing; the driver decodes valid input again right afterwards.

The default run is short (``FAST`` examples per property, ~10 s for the file); the same
properties run with ``LONG`` examples under ``-m fuzz``. ``bench/fuzz_decoders.py`` runs the
decoders for a time budget and prints inputs tried, crashes and hangs.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import os
import random
import socket
import struct
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import FlightMode
from companion.drivers.can.bus import CanBusConfig, CanLink
from companion.drivers.can.codec_errors import CanCodecError
from companion.drivers.can.force_codec import ForceFrameCodec, Wrench
from companion.drivers.can.force_sensor import CanForceSensor
from companion.drivers.can.mit_codec import (
    AK60_6,
    AK70_10,
    AK80_9,
    MitJointConfig,
    MitLimits,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    special_frame,
)
from companion.drivers.can.servos import CanJointActuators
from companion.drivers.mavlink import MavlinkAutopilot, MavlinkConfig
from companion.drivers.mavlink.plausibility import PlausibilityLimits

REPO = Path(__file__).resolve().parents[1]
RFT_DBC = REPO / "config" / "can" / "robotous_rft.dbc"

#: One input taking longer than this [s] is a hang.
HANG_S = 1.0
#: Examples per property in the default run, and under ``-m fuzz`` (``FUZZ_EXAMPLES`` sets it).
FAST, LONG = 100, int(os.environ.get("FUZZ_EXAMPLES", "20000"))

_HEALTH = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
fast = settings(max_examples=FAST, deadline=None, suppress_health_check=_HEALTH)
long = settings(max_examples=LONG, deadline=None, suppress_health_check=_HEALTH)

pytestmark = pytest.mark.timeout(120)  # a real hang fails the test instead of stalling CI

_R = TypeVar("_R")


def timed(fn: Callable[..., _R], *args: Any, **kw: Any) -> _R:
    """Call ``fn``; fail if it took longer than HANG_S (a hang, as the issue counts them)."""
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    dt = time.perf_counter() - t0
    assert dt < HANG_S, f"{getattr(fn, '__name__', fn)} took {dt:.2f} s on one input"
    return out


def errors(health_counts: Any) -> int:
    return sum(health_counts.values())


# ============================================================================ byte mutation
# ops: (kind, position, value); positions are taken modulo the current length
MUTATION_KINDS = ("flip", "truncate", "insert", "delete", "set", "duplicate", "crc", "msgid", "length")
mutation_ops = st.lists(
    st.tuples(st.sampled_from(MUTATION_KINDS), st.integers(0, 1 << 16), st.integers(0, 1 << 24)),
    max_size=6,
)


def mutate(data: bytes, ops: Sequence[tuple[str, int, int]]) -> bytes:
    """Apply byte-level mutations to one frame (any frame format: MAVLink, CAN payload)."""
    b = bytearray(data)
    for kind, pos, value in ops:
        n = len(b)
        if kind == "insert":
            b.insert(pos % (n + 1), value & 0xFF)
            continue
        if n == 0:
            continue
        i = pos % n
        if kind == "flip":
            b[i] ^= 1 << (value % 8)
        elif kind == "truncate":
            del b[i:]
        elif kind == "delete":
            del b[i]
        elif kind == "set":
            b[i] = value & 0xFF
        elif kind == "duplicate":
            b[i:i] = b[i : i + 1 + value % 16]
        elif kind == "crc" and n >= 2:  # MAVLink: the CRC sits after the payload
            b[-1 - (value % 2)] ^= 0xFF
        elif kind == "msgid" and n >= 10 and b[0] == 0xFD:  # MAVLink 2 header bytes 7..9
            b[7:10] = (value & 0xFFFFFF).to_bytes(3, "little")
        elif kind == "length" and n >= 2:  # payload length byte (MAVLink) / first byte (CAN)
            b[1 if b[0] in (0xFD, 0xFE) else 0] = value & 0xFF
    return bytes(b)


# ============================================================================ MAVLink inputs
class _Sink:
    def write(self, _b: bytes) -> None:
        pass


def packer(sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
    """A pymavlink encoder (MAVLink 2) that packs frames as system sysid, component compid."""
    return mavlink.MAVLink(_Sink(), srcSystem=sysid, srcComponent=compid)


f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)
i8, i16 = st.integers(-128, 127), st.integers(-32768, 32767)
i32, i64 = st.integers(-(1 << 31), (1 << 31) - 1), st.integers(-(1 << 63), (1 << 63) - 1)
u64 = st.integers(0, (1 << 64) - 1)


def _vec(strategy: st.SearchStrategy[float], n: int) -> st.SearchStrategy[list[float]]:
    return st.lists(strategy, min_size=n, max_size=n)


#: (message name, strategy of the encode arguments): every message the driver handles, plus
#: one it does not (VFR_HUD), with every field over its whole wire type.
MESSAGES: dict[str, st.SearchStrategy[tuple[Any, ...]]] = {
    "heartbeat": st.tuples(u8, st.sampled_from([12, 3, 8]) | u8, u8, u32, u8),
    "attitude": st.tuples(u32, f32, f32, f32, f32, f32, f32),
    "attitude_quaternion": st.tuples(u32, f32, f32, f32, f32, f32, f32, f32),
    "local_position_ned": st.tuples(u32, f32, f32, f32, f32, f32, f32),
    "odometry": st.tuples(
        u64, st.sampled_from([1, 20, 8, 12]) | u8, st.sampled_from([8, 12, 20]) | u8,
        f32, f32, f32, _vec(f32, 4), f32, f32, f32, f32, f32, f32, _vec(f32, 21), _vec(f32, 21),
    ),
    "sys_status": st.tuples(u32, u32, u32, u16, u16, i16, i8, u16, u16, u16, u16, u16, u16),
    "statustext": st.tuples(
        u8, st.binary(min_size=50, max_size=50) | st.binary(max_size=50), st.integers(0, 3) | u16,
        st.integers(0, 3) | u8,
    ),
    "command_ack": st.tuples(u16, u8, u8, i32, st.sampled_from([0, 1]) | u8, st.sampled_from([0, 191]) | u8),
    "param_value": st.tuples(
        st.sampled_from([b"GUID_OPTIONS", b"MIS_TAKEOFF_ALT"]) | st.binary(max_size=16), f32, u8, u16, u16
    ),
    "timesync": st.tuples(i64, i64),
    "vfr_hud": st.tuples(f32, f32, i16, u16, f32, f32),
}

#: (sysid, compid) of the frames: mostly the autopilot's (1, 1), sometimes anyone.
sources = st.sampled_from([(1, 1)]) | st.tuples(st.integers(1, 255), u8)


@st.composite
def mavlink_frame(draw: st.DrawFn, source: tuple[int, int] | None = None) -> bytes:
    """One valid MAVLink 2 frame of a message the autopilot sends."""
    name = draw(st.sampled_from(sorted(MESSAGES)))
    args = draw(MESSAGES[name])
    sysid, compid = source if source is not None else draw(sources)
    p = packer(sysid, compid)
    msg = getattr(p, f"{name}_encode")(*args)
    return bytes(msg.pack(p))


@st.composite
def spliced(draw: st.DrawFn) -> list[bytes]:
    """Datagrams: each a splice of mutated valid frames and garbage."""
    out = []
    for _ in range(draw(st.integers(1, 4))):
        parts = []
        for _ in range(draw(st.integers(1, 4))):
            parts.append(mutate(draw(mavlink_frame()), draw(mutation_ops)))
            if draw(st.booleans()):
                parts.append(draw(st.binary(max_size=16)))
        out.append(b"".join(parts))
    return out


def offline_driver(**cfg: Any) -> MavlinkAutopilot:
    """A driver that is never opened: its receive path is driven directly.

    The decoders are fuzzed with random states that teleport the vehicle from frame to
    frame, so the plausibility gate is off (tests/test_mavlink_trust.py tests it)."""
    cfg.setdefault("plausibility", PlausibilityLimits(enabled=False))
    return MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9", **cfg))


def clean_datagram() -> bytes:
    """HEARTBEAT + ATTITUDE + LOCAL_POSITION_NED from the autopilot, all valid."""
    p = packer()
    return b"".join(bytes(m.pack(p)) for m in (
        p.heartbeat_encode(2, 12, 1, 1 << 16, 3),
        p.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        p.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
    ))


def foreign_messages(data: bytes) -> int:
    """How many valid messages in ``data`` a fresh parser finds from other systems (or of
    unhandled types): the driver may ignore those without counting anything."""
    oracle = mavlink.MAVLink(_Sink())
    oracle.robust_parsing = True
    try:
        msgs = oracle.parse_buffer(data) or []
    except Exception:
        return 0
    return sum(
        1 for m in msgs
        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_")
        and (m.get_srcSystem(), m.get_srcComponent()) != (1, 1)
    )


def check_driver_state(ap: MavlinkAutopilot) -> None:
    """What the rest of the app reads from the driver is finite and well-formed."""
    s = ap.latest_state()
    if s is not None:
        values = (*s.position_m, *s.velocity_m_s, *s.attitude_rad, *s.body_rate_rad_s)
        assert all(math.isfinite(v) for v in values), s
        assert -math.pi <= s.attitude_rad[2] <= math.pi, s  # yaw wrapped
    st_ = ap.status()
    assert isinstance(st_.mode, FlightMode) and isinstance(st_.armed, bool)
    assert isinstance(st_.status_text, str)
    for v in (st_.battery_v, st_.battery_remaining):
        assert math.isnan(v) or math.isfinite(v)
    assert len(ap._text_chunks) <= 4  # long-STATUSTEXT buffers stay bounded
    h = ap.health()
    assert all(isinstance(k, str) and n > 0 for k, n in h.error_counts.items())


def feed_datagrams(ap: MavlinkAutopilot, datagrams: Sequence[bytes]) -> None:
    """Every datagram is used, counted or (only if it holds other systems' frames) ignored."""
    for data in datagrams:
        before = errors(ap.health().error_counts)
        n = timed(ap.receive_bytes, data, datagram=True)
        assert n >= 0
        counted = errors(ap.health().error_counts) - before
        if data:
            assert n > 0 or counted > 0 or foreign_messages(data) > 0, data.hex()
        assert ap._mav.buf_len() == 0  # the next datagram starts clean
        check_driver_state(ap)


def assert_recovers(ap: MavlinkAutopilot) -> None:
    seq = ap.latest_state().seq if ap.latest_state() is not None else -1
    assert ap.receive_bytes(clean_datagram()) == 3
    s = ap.latest_state()
    assert s is not None and s.seq > seq and s.position_m == pytest.approx((1.0, -2.0, 3.0))


def prop_mavlink_random_datagrams(datagrams: list[bytes]) -> None:
    ap = offline_driver()
    feed_datagrams(ap, datagrams)
    assert_recovers(ap)


def prop_mavlink_valid_frames(frames: list[bytes]) -> None:
    """Unmutated frames from the autopilot are handled or refused as invalid, one each."""
    ap = offline_driver()
    for data in frames:
        before = dict(ap.health().error_counts)
        n = timed(ap.receive_bytes, data)
        after = ap.health().error_counts
        new = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
        # a valid frame is handled (n == 1); a handled frame may still count a refused value
        assert n == 1, (data.hex(), new)
        # ...and never makes a handler raise (that would be counted as "decode")
        assert set(new) <= {"invalid_value", "statustext_lost", "flavour_mismatch"}, new
        check_driver_state(ap)
    assert_recovers(ap)


def prop_mavlink_mutated_datagrams(datagrams: list[bytes]) -> None:
    ap = offline_driver()
    feed_datagrams(ap, datagrams)
    assert_recovers(ap)


def prop_mavlink_stream(case: tuple[bytes, list[int]]) -> None:
    """Serial/TCP path: the same bytes split anywhere; the parser stays bounded and resyncs."""
    data, cuts = case
    ap = offline_driver()
    bounds = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    for a, b in itertools.pairwise(bounds):
        assert timed(ap.receive_bytes, data[a:b], datagram=False) >= 0
        assert ap._mav.buf_len() <= 280  # at most one MAVLink 2 frame (with signature) waits
        check_driver_state(ap)
    seq = ap.latest_state().seq if ap.latest_state() is not None else -1
    handled = sum(ap.receive_bytes(clean_datagram(), datagram=False) for _ in range(6))
    assert handled >= 3
    s = ap.latest_state()
    assert s is not None and s.seq > seq


KEY = bytes(range(32))


def signed_packer(ap: MavlinkAutopilot, link_id: int) -> mavlink.MAVLink:
    p = packer()
    p.signing.secret_key = KEY
    p.signing.sign_outgoing = True
    p.signing.link_id = link_id
    p.signing.timestamp = ap._mav.signing.timestamp + 1
    return p


def prop_mavlink_signed(
    case: tuple[list[tuple[tuple[str, tuple[Any, ...]], list[tuple[str, int, int]]]], int, list[bytes]],
) -> None:
    """A signing link handles only genuine signed frames: noise cannot forge a signature."""
    frames, link_id, unsigned = case
    ap = offline_driver()
    ap.setup_signing(KEY, allow_unsigned=False, link_id=0)
    p = signed_packer(ap, link_id)
    genuine: set[bytes] = set()
    handled: list[bytes] = []
    handle = ap._handle

    def spy(m: Any) -> bool:
        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_"):
            handled.append(bytes(m.get_msgbuf()))
        return handle(m)

    ap._handle = spy  # type: ignore[method-assign]
    for (name, args), ops in frames:
        data = bytes(getattr(p, f"{name}_encode")(*args).pack(p))
        genuine.add(data)
        timed(ap.receive_bytes, mutate(data, ops))
        check_driver_state(ap)
    for data in unsigned:  # valid frames, but not signed: refused
        assert timed(ap.receive_bytes, data) == 0
    assert set(handled) <= genuine, "a frame with a signature nobody made was accepted"
    # the link still works for correctly signed frames
    hb = bytes(p.heartbeat_encode(2, 12, 1, 1 << 16, 3).pack(p))
    assert ap.receive_bytes(hb) == 1


signed_messages = st.sampled_from(sorted(MESSAGES)).flatmap(lambda n: st.tuples(st.just(n), MESSAGES[n]))

random_datagrams = st.lists(st.binary(max_size=300), min_size=1, max_size=5)
valid_frames = st.lists(mavlink_frame(source=(1, 1)), min_size=1, max_size=8)
stream_input = st.tuples(
    st.lists(mavlink_frame() | st.binary(max_size=40), max_size=8).map(b"".join), st.lists(u16, max_size=8)
)
signed_input = st.tuples(
    st.lists(st.tuples(signed_messages, mutation_ops), min_size=1, max_size=5),
    u8,
    st.lists(mavlink_frame(source=(1, 1)), max_size=2),
)


test_mavlink_random_datagrams = fast(given(random_datagrams)(prop_mavlink_random_datagrams))
test_mavlink_valid_frames_of_every_message = fast(given(valid_frames)(prop_mavlink_valid_frames))
test_mavlink_mutated_and_spliced_frames = fast(given(spliced())(prop_mavlink_mutated_datagrams))
test_mavlink_byte_stream = fast(given(stream_input)(prop_mavlink_stream))
test_mavlink_signed_link = fast(given(signed_input)(prop_mavlink_signed))

fuzz = pytest.mark.fuzz
test_long_mavlink_random_datagrams = fuzz(long(given(random_datagrams)(prop_mavlink_random_datagrams)))
test_long_mavlink_valid_frames = fuzz(long(given(valid_frames)(prop_mavlink_valid_frames)))
test_long_mavlink_mutated = fuzz(long(given(spliced())(prop_mavlink_mutated_datagrams)))
test_long_mavlink_byte_stream = fuzz(long(given(stream_input)(prop_mavlink_stream)))
test_long_mavlink_signed_link = fuzz(long(given(signed_input)(prop_mavlink_signed)))


def test_nan_telemetry_is_refused_and_counted() -> None:
    """A valid frame with NaN/inf position or attitude never reaches the state (fuzz finding)."""
    ap = offline_driver()
    p = packer()
    nan, inf = float("nan"), float("inf")
    assert ap.receive_bytes(clean_datagram()) == 3
    good = ap.latest_state()
    for msg in (
        p.attitude_encode(11, nan, 0.0, 0.0, 0.0, 0.0, 0.0),
        p.attitude_encode(11, 0.0, 0.0, 0.0, 0.0, inf, 0.0),
        p.attitude_quaternion_encode(11, nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        p.attitude_quaternion_encode(11, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # zero quaternion
        p.local_position_ned_encode(11, 1.0, nan, 0.0, 0.0, 0.0, 0.0),
        p.local_position_ned_encode(11, 1.0, 0.0, 0.0, -inf, 0.0, 0.0),
        p.odometry_encode(0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, nan, 0.0, 0.0,
                          [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [nan] * 21, [nan] * 21),
    ):
        assert ap.receive_bytes(bytes(msg.pack(p))) == 1
        assert ap.latest_state() == good
    assert ap.health().error_counts["invalid_value"] == 7
    # ODOMETRY with an unknown attitude (q[0] = NaN) and a body-frame velocity: the velocity
    # cannot be rotated into the world, so it is not used; the position still is
    ap.receive_bytes(bytes(p.odometry_encode(
        0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 4.0, 0.0, 0.0,
        [nan, 0.0, 0.0, 0.0], 1.0, 0.0, 0.0, nan, nan, nan, [nan] * 21, [nan] * 21).pack(p)))
    s = ap.latest_state()
    assert s is not None and s.position_m[0] == 4.0 and s.velocity_m_s == good.velocity_m_s
    check_driver_state(ap)


def test_long_statustext_buffers_are_bounded_and_never_mix_texts() -> None:
    """Chunked STATUSTEXTs whose last chunk is lost must not pile up or prefix the next text."""
    ap = offline_driver()
    p = packer()
    for i in range(1, 2000):  # first chunks only: every text loses its tail
        ap.receive_bytes(bytes(p.statustext_encode(4, b"x" * 50, i, 0).pack(p)))
    assert len(ap._text_chunks) <= 4
    ap.receive_bytes(bytes(p.statustext_encode(4, b"A" * 50, 7, 0).pack(p)))  # tail lost
    ap.receive_bytes(bytes(p.statustext_encode(4, b"new text", 7, 0).pack(p)))  # id reused
    assert ap.status().status_text == "new text"
    ap.receive_bytes(bytes(p.statustext_encode(4, b"B" * 50, 9, 0).pack(p)))
    ap.receive_bytes(bytes(p.statustext_encode(4, b"end", 9, 2).pack(p)))  # chunk 1 lost
    assert ap.status().status_text == "new text"
    ap.receive_bytes(bytes(p.statustext_encode(4, b"C" * 50, 9, 0).pack(p)))
    ap.receive_bytes(bytes(p.statustext_encode(4, b"end", 9, 1).pack(p)))
    assert ap.status().status_text == "C" * 50 + "end"
    assert ap.health().error_counts["statustext_lost"] >= 1995


def test_one_corrupted_signature_block_does_not_kill_a_signed_link() -> None:
    """The signature block is outside the CRC: a bit flip in its timestamp used to push the
    stream's timestamp far ahead, and every genuine frame after it was refused (fuzz finding
    in pymavlink's check_signature; the driver's parser checks in the right order)."""
    ap = offline_driver()
    ap.setup_signing(KEY, allow_unsigned=False)
    p = signed_packer(ap, link_id=3)

    def heartbeat() -> bytes:
        return bytes(p.heartbeat_encode(2, 12, 1, 1 << 16, 3).pack(p))

    assert ap.receive_bytes(heartbeat()) == 1
    bad = bytearray(heartbeat())
    bad[-7] ^= 0x80  # the top byte of the 48-bit timestamp: ~1.4e4 years ahead
    assert ap.receive_bytes(bytes(bad)) == 0
    assert ap.health().error_counts["signature"] == 1
    assert [ap.receive_bytes(heartbeat()) for _ in range(3)] == [1, 1, 1]
    replay = heartbeat()
    assert ap.receive_bytes(replay) == 1
    assert ap.receive_bytes(replay) == 0  # a replayed frame is still refused
    assert ap.health().error_counts["signature"] == 2


def test_mutated_datagrams_over_a_real_udp_socket() -> None:
    """The asyncio UDP path (datagram_received -> receive_bytes) with 600 mutated datagrams."""
    rng = random.Random(5)
    p = packer()
    seeds = [clean_datagram(), bytes(p.statustext_encode(4, b"x" * 50, 3, 0).pack(p))]

    async def main() -> None:
        loop = asyncio.get_running_loop()
        failures: list[dict[str, Any]] = []
        loop.set_exception_handler(lambda _loop, ctx: failures.append(ctx))
        ap = MavlinkAutopilot(MavlinkConfig(url="udpin:127.0.0.1:0"))
        await ap.open()
        try:
            assert ap.local_address is not None
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                for i in range(600):
                    seed = seeds[i % len(seeds)]
                    ops = [(rng.choice(MUTATION_KINDS), rng.getrandbits(16), rng.getrandbits(24))
                           for _ in range(rng.randint(0, 5))]
                    data = mutate(seed, ops) if i % 3 else rng.randbytes(rng.randint(0, 300))
                    tx.sendto(data, ap.local_address)
                    if i % 50 == 0:
                        await asyncio.sleep(0.001)
                await asyncio.sleep(0.1)
                tx.sendto(clean_datagram(), ap.local_address)
                for _ in range(200):
                    await asyncio.sleep(0.005)
                    s = ap.latest_state()
                    if s is not None and s.position_m == pytest.approx((1.0, -2.0, 3.0)):
                        break
            finally:
                tx.close()
            assert ap.latest_state() is not None
            assert ap.latest_state().position_m == pytest.approx((1.0, -2.0, 3.0))
            assert ap.health().errors > 100
            check_driver_state(ap)
        finally:
            await ap.close()
        assert failures == []

    asyncio.run(asyncio.wait_for(main(), 30))


# ============================================================================ CAN inputs
JOINTS = (
    MitJointConfig(can_id=0x21, limits=AK80_9, direction=1, zero_offset_rad=0.0),
    MitJointConfig(can_id=0x22, limits=AK70_10, direction=-1, zero_offset_rad=0.5),
    MitJointConfig(can_id=0x23, limits=AK60_6, direction=1, zero_offset_rad=-1.0, max_temperature_c=60.0),
)
REPLY_ID = 0x000
SERVO_IDS = {REPLY_ID, *(j.can_id for j in JOINTS)}
interesting_ids = st.sampled_from([REPLY_ID, 0x21, 0x22, 0x23, 0x24, 0x01, 0x02, 0x64, 0x7FF])
can_ids = interesting_ids | st.integers(0, 0x7FF) | st.integers(0, 0x1FFFFFFF)
any_float = st.floats(allow_nan=True, allow_infinity=True)


def message(aid: int, data: bytes, *, extended: bool = False, remote: bool = False,
            error: bool = False, fd: bool = False) -> can.Message:
    """A frame as python-can delivers it (no checks: the wire may carry anything)."""
    return can.Message(arbitration_id=aid, data=data, is_extended_id=extended, is_remote_frame=remote,
                       is_error_frame=error, is_fd=fd or len(data) > 8, check=False)


@st.composite
def reply_payload(draw: st.DrawFn) -> bytes:
    """A valid CubeMars reply (any motor id, any values, clamped by the encoder)."""
    motor = draw(st.sampled_from([j.can_id for j in JOINTS]) | u8)
    limits = draw(st.sampled_from([AK80_9, AK70_10, AK60_6]))
    return encode_reply(motor, draw(any_float), draw(any_float), draw(any_float), draw(any_float),
                        draw(u8), limits)


@st.composite
def can_frame(draw: st.DrawFn, payloads: st.SearchStrategy[bytes]) -> can.Message:
    """A frame: mostly standard data frames on interesting ids, sometimes anything."""
    kind = draw(st.sampled_from(["data"] * 6 + ["extended", "remote", "error", "fd"]))
    aid = draw(interesting_ids if kind == "data" and draw(st.booleans()) else can_ids)
    if kind == "fd":
        return message(aid & 0x7FF, draw(st.binary(min_size=9, max_size=64)), fd=True)
    data = draw(payloads | st.binary(max_size=8))
    data = mutate(data, draw(mutation_ops))[:8] if draw(st.booleans()) else data[:64]
    return message(aid & (0x1FFFFFFF if kind == "extended" else 0x7FF), data,
                   extended=kind == "extended", remote=kind == "remote", error=kind == "error")


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-4
        return self.t


def servo_driver() -> CanJointActuators:
    link = CanLink(CanBusConfig("virtual", f"fuzz-{uuid.uuid4().hex[:8]}"), "arm.can")
    return CanJointActuators(link, JOINTS, "arm.can", reply_id=REPLY_ID, clock=FakeClock())


def _in_range(x: float, lim: float) -> bool:
    return math.isfinite(x) and -lim - 1e-9 <= x <= lim + 1e-9


def check_servo_state(act: CanJointActuators) -> None:
    """Every joint's state is unset (NaN) or finite and within its servo model's ranges."""
    for i, j in enumerate(JOINTS):
        lim, d, off = j.limits, j.direction, j.zero_offset_rad
        if math.isnan(act._pos[i]):
            assert math.isnan(act._vel[i]) and math.isnan(act._tau[i])
            continue
        assert _in_range(d * (act._pos[i] - off), lim.p_max_rad)
        assert _in_range(act._vel[i], lim.v_max_rad_s)
        assert _in_range(act._tau[i], lim.t_max_nm)
        # a 6-byte reply carries no temperature: NaN, never a made-up number
        assert math.isnan(act._temp[i]) or -40.0 <= act._temp[i] <= 215.0
        assert 0 <= act._err[i] <= 255
    s = act.latest()
    if s is not None:
        assert all(math.isfinite(v) for v in (*s.position_rad, *s.velocity_rad_s, *s.torque_nm))


def prop_servo_frames(frames: list[can.Message]) -> None:
    act = servo_driver()
    for msg in frames:
        h0 = act.health()
        state0 = (list(act._pos), list(act._vel), list(act._tau), list(act._temp), list(act._err))
        for i in range(len(JOINTS)):  # as if a command had gone to every joint: a reply is owed
            act._gate.owe(i, math.inf)
        timed(act._on_frame, msg)
        h1 = act.health()
        used = h1.samples - h0.samples
        counted = h1.errors - h0.errors
        ours = (not msg.is_extended_id and not msg.is_remote_frame
                and msg.arbitration_id in SERVO_IDS)
        if msg.is_error_frame:
            assert counted == 1 and used == 0
        elif ours:
            assert used == 1 or counted >= 1, (hex(msg.arbitration_id), bytes(msg.data).hex())
        else:  # someone else's frame: nothing changes
            assert used == 0 and counted == 0
            assert state0 == (act._pos, act._vel, act._tau, act._temp, act._err)
        if used:
            # the driver's inline decoding agrees with the pure codec of the same bytes
            data = bytes(msg.data)
            i = [j.can_id for j in JOINTS].index(data[0])
            j = JOINTS[i]
            r = decode_reply(data, j.limits)
            # the driver reports the middle of the firmware's truncation bin: half a step
            # above the codec's value (the bin start)
            lim = j.limits
            half_p, half_v, half_t = (0.0 if data[1:3] == b"\xff\xff" else lim.p_max_rad / 65535,
                                      0.0 if v_code(data) == 4095 else lim.v_max_rad_s / 4095,
                                      0.0 if t_code(data) == 4095 else lim.t_max_nm / 4095)
            assert act._pos[i] == pytest.approx(j.direction * (r.position_rad + half_p) + j.zero_offset_rad)
            assert act._vel[i] == pytest.approx(j.direction * (r.velocity_rad_s + half_v))
            assert act._tau[i] == pytest.approx(j.direction * (r.torque_nm + half_t))
            if math.isnan(r.temperature_c):
                assert math.isnan(act._temp[i])
            elif math.isnan(state0[3][i]):  # the first temperature of the joint
                assert act._temp[i] == r.temperature_c
            else:  # believed, or the last believed kept while a faster change awaits confirmation
                assert act._temp[i] in (r.temperature_c, state0[3][i])
            assert act._err[i] == r.error_code
        check_servo_state(act)


def v_code(data: bytes) -> int:
    return (data[3] << 4) | (data[4] >> 4)


def t_code(data: bytes) -> int:
    return ((data[4] & 0xF) << 8) | data[5]


servo_frames = st.lists(can_frame(reply_payload()), min_size=1, max_size=20)
test_servo_receive_path = fast(given(servo_frames)(prop_servo_frames))
test_long_servo_receive_path = fuzz(long(given(servo_frames)(prop_servo_frames)))


# ---------------------------------------------------------------- force sensor
_CODEC = ForceFrameCodec(RFT_DBC, "arm.force")
AXES = ("+z", "+x", "+y")  # output x = sensor z, y = sensor x, z = sensor y (a rotation)
#: largest magnitudes the RFT layout can carry: int16 / 50 N; torque int16 / 2000 N m
F_MAX, T_MAX = 32768 / 50.0, 32768 / 2000.0


@st.composite
def rft_payloads(draw: st.DrawFn) -> bytes:
    """One data frame of a valid reading (either half), any wrench and status."""
    f = (draw(any_float), draw(any_float), draw(any_float))
    t = (draw(any_float), draw(any_float), draw(any_float))
    w = Wrench(f, t, draw(u8))
    frames = _CODEC.encode_reading(w)
    return frames[draw(st.integers(0, len(frames) - 1))][1]


@st.composite
def rft_frame(draw: st.DrawFn) -> can.Message:
    """Frames on the sensor's ids most of the time, in and out of order."""
    if draw(st.integers(0, 3)) == 0:
        return draw(can_frame(rft_payloads()))
    payload = draw(rft_payloads())
    aid = draw(st.sampled_from([0x01, 0x02]))
    if draw(st.booleans()):
        payload = mutate(payload, draw(mutation_ops))
    return message(aid, payload[:64])


@st.composite
def rft_readings(draw: st.DrawFn) -> list[can.Message]:
    """Mostly well-ordered pairs, with faults mixed in."""
    out: list[can.Message] = []
    for _ in range(draw(st.integers(1, 10))):
        if draw(st.booleans()):
            f = (draw(finite32), draw(finite32), draw(finite32))
            t = (draw(finite32), draw(finite32), draw(finite32))
            w = Wrench(f, t, draw(u8))
            out += [message(fid, data) for fid, data in _CODEC.encode_reading(w)]
        else:
            out.append(draw(rft_frame()))
    return out


def rft_by_hand(first: bytes, second: bytes) -> tuple[tuple[float, ...], int]:
    """The RFT manual's layout, decoded without the DBC: Fx Fy Fz Tx Ty Tz (sensor frame),
    overload status. 16 bytes: 0x0B, Fx Fy Fz (int16 BE / 50 N), Tx Ty Tz (int16 BE / 2000
    N m), status."""
    b = first + second
    fx, fy, fz, tx, ty, tz = struct.unpack(">6h", b[1:13])
    return (fx / 50.0, fy / 50.0, fz / 50.0, tx / 2000.0, ty / 2000.0, tz / 2000.0), b[13]


def prop_force_frames(frames: list[can.Message]) -> None:
    # the decoder under test, not the plausibility gate (its own tests: test_can_attack.py):
    # the fake clock does not move, so any change of the reading would be an infinite rate
    sensor = CanForceSensor(CanLink(CanBusConfig("virtual", "fuzz-force"), "arm.force"), RFT_DBC,
                            "arm.force", axes=AXES, clock=FakeClock(),
                            max_force_rate_n_s=1e300, max_torque_rate_nm_s=1e300)
    pending: bytes | None = None  # the newest valid first half, if it was the last data frame
    for msg in frames:
        h0 = sensor.health()
        latest0 = sensor.latest()
        timed(sensor._on_frame, msg)
        h1 = sensor.health()
        used = h1.samples - h0.samples
        overloads = h1.error_counts.get("overload", 0) - h0.error_counts.get("overload", 0)
        counted = h1.errors - h0.errors - overloads  # faults of the frame, not of the sensor
        data = bytes(msg.data)
        ours = (not msg.is_error_frame and not msg.is_extended_id and not msg.is_remote_frame
                and msg.arbitration_id in (0x01, 0x02))
        first_half = ours and msg.arbitration_id == 0x01 and len(data) == 8 and data[0] == 0x0B
        if msg.is_error_frame:
            assert counted == 1 and used == 0
        elif not ours:
            assert used == 0 and counted == 0 and sensor.latest() == latest0
        elif first_half:
            assert used == 0  # waits for its second half (and counts a lost incomplete reading)
        else:
            assert used == 1 or counted >= 1, (hex(msg.arbitration_id), data.hex())
            if pending is not None and msg.arbitration_id == 0x02 and len(data) == 8:
                assert used == 1 and counted == 0  # a valid pair always makes a reading
        if used:
            assert pending is not None and msg.arbitration_id == 0x02
            sensor_w, status = rft_by_hand(pending, data)
            s = sensor.latest()
            assert s is not None
            want = (sensor_w[2], sensor_w[0], sensor_w[1], sensor_w[5], sensor_w[3], sensor_w[4])
            assert (*s.force_n, *s.torque_nm) == pytest.approx(want, abs=1e-9)
            assert s.status == status
            assert overloads == (1 if status and status != (latest0.status if latest0 else 0) else 0)
        else:
            assert overloads == 0
        if ours:
            pending = data if first_half else None
        s = sensor.latest()
        if s is not None:
            assert all(math.isfinite(v) and abs(v) <= F_MAX for v in s.force_n)
            assert all(math.isfinite(v) and abs(v) <= T_MAX + 0.13 for v in s.torque_nm)
            assert 0 <= s.status <= 255


force_frames = rft_readings()
test_force_sensor_receive_path = fast(given(force_frames)(prop_force_frames))
test_long_force_sensor_receive_path = fuzz(long(given(force_frames)(prop_force_frames)))


# ---------------------------------------------------------------- pure codecs
LIMITS = st.sampled_from([AK80_9, AK70_10, AK60_6, MitLimits(1.0, 1.0, 1.0, 1.0, 1.0)])


def prop_mit_codecs(case: tuple[bytes, MitLimits]) -> None:
    """decode_reply / decode_command / special_frame on any bytes: values within the model's
    ranges, or CanCodecError for a wrong length; nothing else."""
    data, limits = case
    kind = timed(special_frame, data)
    assert kind is None or (len(data) == 8 and data[:7] == b"\xff" * 7)
    for decoder in (decode_reply, decode_command):
        # a reply may be 6-8 bytes (6: no temperature, 7: no error code), a command only 8
        lengths = (6, 7, 8) if decoder is decode_reply else (8,)
        try:
            out = timed(decoder, data, limits)
        except CanCodecError:
            assert len(data) not in lengths
            continue
        assert len(data) in lengths
        if decoder is decode_reply:
            assert _in_range(out.position_rad, limits.p_max_rad)
            assert _in_range(out.velocity_rad_s, limits.v_max_rad_s)
            assert _in_range(out.torque_nm, limits.t_max_nm)
            assert (math.isnan(out.temperature_c) if len(data) == 6 else -40 <= out.temperature_c <= 215)
            assert 0 <= out.error_code <= 255
        else:
            assert _in_range(out.position_rad, limits.p_max_rad)
            assert _in_range(out.velocity_rad_s, limits.v_max_rad_s)
            assert 0 <= out.kp <= limits.kp_max + 1e-9 and 0 <= out.kd <= limits.kd_max + 1e-9
            assert _in_range(out.torque_ff_nm, limits.t_max_nm)
            # the decoded command re-encodes to a command within one code of the same bytes
            again = encode_command(out.position_rad, out.velocity_rad_s, out.kp, out.kd,
                                   out.torque_ff_nm, limits)
            assert decode_command(again, limits).position_rad == pytest.approx(
                out.position_rad, abs=2 * limits.p_max_rad / 0xFFFF + 1e-12)


def prop_force_codec(case: tuple[int, bytes]) -> None:
    """decode_frame / parse_command on any bytes: physical values within the DBC's ranges, or
    CanCodecError; nothing else."""
    index, data = case
    try:
        values = timed(_CODEC.decode_frame, index, data)
    except CanCodecError as exc:
        assert exc.kind in ("decode", "unexpected_response")
    else:
        assert len(data) == 8
        for name, v in values.items():
            assert math.isfinite(v), name
            assert abs(v) <= F_MAX if name.startswith("F") else abs(v) <= 256
    try:
        code, param = timed(_CODEC.parse_command, data)
    except CanCodecError:
        assert len(data) != 8
    else:
        assert 0 <= code <= 255 and 0 <= param <= 255


mit_input = st.tuples(st.binary(max_size=12) | reply_payload(), LIMITS)
force_codec_input = st.tuples(st.integers(0, 1), st.binary(max_size=12) | rft_payloads())
test_mit_codecs = fast(given(mit_input)(prop_mit_codecs))
test_force_codec = fast(given(force_codec_input)(prop_force_codec))
test_long_mit_codecs = fuzz(long(given(mit_input)(prop_mit_codecs)))
test_long_force_codec = fuzz(long(given(force_codec_input)(prop_force_codec)))


# ---------------------------------------------------------------- a real (virtual) bus
def test_mutated_frames_over_a_real_virtual_bus() -> None:
    """Servos and force sensor on one CanLink: 2000 random and mutated frames through the
    python-can Notifier; no callback fails, faults are counted, both still decode."""
    rng = random.Random(7)
    ch = f"fuzz-bus-{uuid.uuid4().hex[:8]}"
    seeds = [encode_reply(0x21, 0.1, 0.0, 0.0, 30, 0, AK80_9), *(d for _, d in _CODEC.encode_reading(
        Wrench((1.0, 2.0, 3.0), (0.1, 0.2, 0.3))))]

    async def main() -> None:
        link = CanLink(CanBusConfig("virtual", ch), "arm.can")
        act = CanJointActuators(link, JOINTS, "arm.can", reply_id=REPLY_ID)
        sensor = CanForceSensor(link, RFT_DBC, "arm.force", start_on_open=False)
        tx = can.Bus(interface="virtual", channel=ch)
        try:
            async with act, sensor:
                for i in range(2000):
                    aid = rng.choice([REPLY_ID, 0x21, 0x22, 0x23, 0x01, 0x02, rng.getrandbits(11)])
                    ops = [(rng.choice(MUTATION_KINDS), rng.getrandbits(16), rng.getrandbits(24))
                           for _ in range(rng.randint(0, 4))]
                    data = mutate(rng.choice(seeds), ops)[:8]
                    ext = rng.random() < 0.05
                    tx.send(can.Message(arbitration_id=aid | (rng.getrandbits(18) << 11 if ext else 0),
                                        data=data, is_extended_id=ext))
                    if i % 100 == 0:
                        await asyncio.sleep(0.002)
                # the fuzz answered in the joints' names unasked: contested (drivers/can/servos.py)
                # until contest_hold_s after; then one reply to a frame the driver sent is believed
                await asyncio.sleep(0.06)
                for _ in range(3):
                    await act.zero_position(0)
                    tx.send(can.Message(arbitration_id=REPLY_ID, data=seeds[0], is_extended_id=False))
                    for fid, d in _CODEC.encode_reading(Wrench((1.0, 2.0, 3.0), (0.1, 0.2, 0.3))):
                        tx.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False))
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline:
                    await asyncio.sleep(0.01)
                    s = sensor.latest()
                    if (s is not None and s.force_n == pytest.approx((1.0, 2.0, 3.0))
                            and act._pos[0] == pytest.approx(0.1, abs=1e-3)):
                        break
                assert link.callback_errors == 0
                assert act.health().errors > 100 and sensor.health().errors > 100
                s = sensor.latest()
                assert s is not None and s.force_n == pytest.approx((1.0, 2.0, 3.0))
                assert act._pos[0] == pytest.approx(0.1, abs=1e-3)
                check_servo_state(act)
        finally:
            tx.shutdown()

    asyncio.run(asyncio.wait_for(main(), 30))


def test_fuzz_helpers_can_fail() -> None:
    """The checks are not vacuous: a NaN state, an out-of-range joint or a slow decoder fail."""
    ap = offline_driver()
    ap.receive_bytes(clean_datagram())
    ap._pos = (float("nan"), 0.0, 0.0)
    ap._emit_state()
    with pytest.raises(AssertionError):
        check_driver_state(ap)
    act = servo_driver()
    act._pos[0], act._vel[0], act._tau[0], act._temp[0] = 99.0, 0.0, 0.0, 20.0
    with pytest.raises(AssertionError):
        check_servo_state(act)
    with pytest.raises(AssertionError, match="took"):
        timed(time.sleep, HANG_S + 0.05)
