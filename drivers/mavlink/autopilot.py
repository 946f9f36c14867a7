"""MavlinkAutopilot: the `Autopilot` protocol over MAVLink 2 (PX4 or ArduPilot flavour).

Pure core, thin async shell: ``receive_bytes(data)`` feeds pymavlink's ``MAVLink`` parser
(robust mode: garbage, bad CRC, bad signatures and unknown ids come back as values and
are counted in ``health()``, never raised) and updates the state; the asyncio shell owns
the transport, the companion heartbeat, the link watchdog and COMMAND_LONG/COMMAND_ACK
exchanges. All frame conversion goes through :mod:`.frames`, all thrust mapping through
:mod:`.thrust_map`, all mode numbers through :mod:`.modes`.

Timing rules (interfaces.md, checked against PX4/ArduPilot sources):

* companion HEARTBEAT at ``heartbeat_rate_hz`` (1 Hz) from an asyncio task that asks the
  app's ``healthy()`` callback before every beat: a sick app stops beating;
* link loss: no autopilot HEARTBEAT for ``heartbeat_timeout_s`` (1.3 s: a silence is
  reported within 1.5 s, and 0.3 s of heartbeat jitter is tolerated) -> ``link_ok`` False;
  a heartbeat brings it back (and the message rates are requested again, the autopilot
  may have rebooted);
* every SET_ATTITUDE_TARGET is the offboard keep-alive; there is no background re-sender,
  so a hung control loop lets PX4's COM_OF_LOSS_T / ArduPilot's GUID_TIMEOUT fire;
* a stall of the companion itself is not a link loss: before the heartbeat (or telemetry)
  age is judged, the datagrams queued on the socket during the stall are read;
* the autopilot named by HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4 / _ARDUPILOTMEGA) must be
  the profile's flavour: otherwise every command is refused (FlavourMismatchError);
* a mode the autopilot entered by itself while armed (a failsafe, the pilot's switch) is
  reported in ``AutopilotStatus.autopilot_decision``; a refused arm or mode change carries
  the autopilot's reason (the STATUSTEXTs and PX4 EVENTs that came with the refusal).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hashlib
import hmac
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, TypeVar

from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import (
    AsyncDevice,
    AttitudeSetpoint,
    AutopilotStatus,
    CommandRejectedError,
    CommandTimeoutError,
    DeviceHealth,
    DriverConfigError,
    ErrorCounter,
    Flavour,
    FlavourMismatchError,
    FlightMode,
    LinkLostError,
    MocapPose,
    ThrustTorqueSetpoint,
    UnsupportedCommandError,
    VehicleState,
)

from . import events, frames
from .modes import PX4_AUTO_SUB, PX4_MAIN, decode_mode, encode_mode, mode_name, px4_custom_mode
from .plausibility import PlausibilityGate, PlausibilityLimits
from .thrust_map import ThrustMap, ThrustMapParams
from .transport import Endpoint, make_transport, parse_url

__all__ = [
    "GUID_OPTIONS_THRUST_AS_THRUST",
    "CommandedState",
    "LinkStatus",
    "MavlinkAutopilot",
    "MavlinkConfig",
    "OffboardNotReadyError",
    "StatusText",
    "load_signing_key",
]

#: ArduCopter GUID_OPTIONS bit 3 (value 8), ``SetAttitudeTarget_ThrustAsThrust``.
GUID_OPTIONS_THRUST_AS_THRUST = 8
_FORCE_DISARM_MAGIC = 21196.0
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z

_DEFAULT_RATES: Mapping[str, float] = MappingProxyType(
    {"ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 0.0, "LOCAL_POSITION_NED": 50.0, "SYS_STATUS": 2.0}
)


_T = TypeVar("_T")

events.register()  # PX4's EVENT messages (pymavlink 2.4 has no EVENT)

#: HEARTBEAT.autopilot -> flavour (MAV_AUTOPILOT enum).
_AUTOPILOT_FLAVOUR = {
    mavlink.MAV_AUTOPILOT_PX4: Flavour.PX4,
    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: Flavour.ARDUPILOT,
}
#: The latest state older than this [s] on a UDP link: read what is queued first.
_CATCH_UP_AFTER_S = 0.02
#: After a refused command, texts that trail its COMMAND_ACK are awaited this long [s].
_REFUSAL_TEXT_GRACE_S = 0.15
# mode_confirm_timeout_s counts on the driver's clock (the simulated world's in --sim --wire,
# where the emulator's 1 Hz heartbeat is 1 Hz of that clock); a clock that runs this many
# times slower than the wall, or stops, ends the wait all the same
_CONFIRM_WALL_FACTOR = 10.0
#: Texts of at most this MAV_SEVERITY (WARNING) are a refusal's reason.
_REASON_SEVERITY = mavlink.MAV_SEVERITY_WARNING

#: Long STATUSTEXTs collected at once (chunks of older incomplete ones are discarded).
_MAX_TEXT_ASSEMBLIES = 4


class OffboardNotReadyError(CommandRejectedError):
    """OFFBOARD refused locally: the setpoint stream is not established yet (PX4 rule)."""


@dataclass(frozen=True, slots=True)
class CommandedState:
    """What the companion last asked the autopilot for (None: nothing asked yet).

    armed: the last arm (True) / disarm (False) request. mode: the last mode request
    (takeoff: HOLD for PX4, which ends AUTO.TAKEOFF in AUTO.LOITER; OFFBOARD for ArduCopter,
    which takes off in GUIDED). modes_ok: the reported modes that agree with it (PX4
    AUTO.TAKEOFF reads UNKNOWN; RETURN ends in LAND). seq: counts the requests.
    """

    armed: bool | None = None
    mode: FlightMode | None = None
    modes_ok: frozenset[FlightMode] | None = None
    seq: int = 0


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """The link's binding and the frames it refused (counts since open).

    bound_peer: where setpoints go (udpin: the sender of the autopilot's first valid
    heartbeat; udpout: the configured address; TCP/serial: None). stranger_datagrams:
    UDP datagrams from another address than the bound peer, dropped unparsed.
    foreign_frames: valid frames from other system/component ids (a GCS behind a router,
    a forger using other ids). unbound_frames: autopilot frames before its first heartbeat
    bound a udpin link (dropped). unsigned / bad_signature / replayed: frames refused by
    signing. implausible: telemetry samples refused by the plausibility gate,
    implausible_run: refused in a row (see plausibility.py). setpoints_sent:
    SET_ATTITUDE_TARGET frames handed to the link.
    """

    bound_peer: tuple[str, int] | None
    stranger_datagrams: int
    foreign_frames: int
    unbound_frames: int
    unsigned: int
    bad_signature: int
    replayed: int
    implausible: int
    implausible_run: int
    implausible_attitude: int
    implausible_position: int
    setpoints_sent: int
    last_implausible: str = ""


@dataclass(frozen=True, slots=True)
class StatusText:
    """One STATUSTEXT from the autopilot. severity: MAV_SEVERITY (0 emergency .. 7 debug)."""

    stamp_s: float
    severity: int
    text: str


@dataclass(frozen=True)
class MavlinkConfig:
    """Profile section of a MAVLink autopilot (``autopilot: {backend: mavlink, ...}``).

    url: link, e.g. 'udpin:0.0.0.0:14540', 'udpout:127.0.0.1:14580', 'tcp:host:5760',
      'serial:/dev/ttyAMA0:921600'.
    flavour: 'px4' | 'ardupilot'.
    system_id / component_id: the autopilot's MAVLink ids (the companion uses system_id
      as its own system id, as a companion on the vehicle should).
    companion_component_id: our component id (MAV_COMP_ID_ONBOARD_COMPUTER = 191).
    heartbeat_rate_hz: companion heartbeat rate [Hz]. heartbeat_timeout_s: link loss after
      this long without an autopilot heartbeat [s].
    mass_kg, hover_thrust_normalised, max_thrust_n: thrust map (see thrust_map.py) [kg, -, N].
    thrust_adapt / thrust_adapt_tau_s / thrust_adapt_min_altitude_m: online hover refit.
    signing_key_file: path of a 32-byte key (raw, or 64 hex digits), None = unsigned link.
    signing_allow_unsigned: accept unsigned frames although signing is set up.
    signing_link_id: our MAVLink 2 signing link id (0-255).
    command_timeout_s / command_retries: per attempt wait for COMMAND_ACK [s] / resends.
    mode_confirm_timeout_s: wait for the heartbeat to show a commanded mode/arm state [s].
    message_rates_hz: MAVLink message name -> requested rate [Hz] (<= 0 disables).
    ardupilot_guided_nogps: ArduPilot OFFBOARD is GUIDED_NOGPS (20) instead of GUIDED (4).
    mocap_message: 'auto' (PX4 VISION_POSITION_ESTIMATE, ArduPilot ODOMETRY),
      'vision_position_estimate' or 'odometry'.
    offboard_min_stream_s / offboard_min_rate_hz: PX4 OFFBOARD needs setpoints streamed
      for longer than this [s] at more than this rate [Hz].
    plausibility: what the vehicle can physically do; telemetry beyond it is refused
      (plausibility.py).
    """

    url: str
    flavour: str = "px4"
    system_id: int = 1
    component_id: int = 1
    companion_component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_rate_hz: float = 1.0
    heartbeat_timeout_s: float = 1.3
    mass_kg: float = 2.32
    hover_thrust_normalised: float = 0.5
    max_thrust_n: float = 60.0
    thrust_adapt: bool = True
    thrust_adapt_tau_s: float = 10.0
    thrust_adapt_min_altitude_m: float = 0.3
    signing_key_file: str | None = None
    signing_allow_unsigned: bool = False
    signing_link_id: int = 0
    command_timeout_s: float = 0.5
    command_retries: int = 3
    mode_confirm_timeout_s: float = 2.5  # HEARTBEAT is 1 Hz: one period, one lost, and latency
    message_rates_hz: Mapping[str, float] = field(default_factory=lambda: _DEFAULT_RATES, hash=False)
    ardupilot_guided_nogps: bool = False
    mocap_message: str = "auto"
    offboard_min_stream_s: float = 1.0
    offboard_min_rate_hz: float = 2.0
    plausibility: PlausibilityLimits = field(default_factory=PlausibilityLimits)


def load_signing_key(path: str, field_path: str) -> bytes:
    """Read a 32-byte MAVLink 2 signing key: 32 raw bytes or 64 hex digits (whitespace ok)."""
    try:
        with open(path, "rb") as f:
            raw = f.read(4096)
    except OSError as e:
        raise DriverConfigError(field_path, f"cannot read signing key {path!r}: {e}") from e
    if len(raw) == 32:
        return raw
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    raise DriverConfigError(field_path, f"signing key {path!r} must hold 32 raw bytes or 64 "
                            f"hex digits, found {len(raw)} bytes")


def _validate(cfg: MavlinkConfig, prefix: str) -> tuple[Flavour, Endpoint, dict[int, float]]:
    try:
        flavour = Flavour(cfg.flavour)
    except ValueError:
        raise DriverConfigError(
            f"{prefix}.flavour", f"must be 'px4' or 'ardupilot', got {cfg.flavour!r}"
        ) from None
    if flavour is Flavour.SIM:
        raise DriverConfigError(f"{prefix}.flavour", "'sim' is not a MAVLink flavour")
    ep = parse_url(cfg.url, f"{prefix}.url")
    for name, lo, hi in (("system_id", 1, 255), ("component_id", 0, 255),
                         ("companion_component_id", 1, 255), ("signing_link_id", 0, 255)):
        v = getattr(cfg, name)
        if not isinstance(v, int) or not lo <= v <= hi:
            raise DriverConfigError(f"{prefix}.{name}", f"must be an integer in [{lo}, {hi}], got {v!r}")
    for name in ("heartbeat_rate_hz", "heartbeat_timeout_s", "mass_kg", "max_thrust_n",
                 "command_timeout_s", "mode_confirm_timeout_s", "thrust_adapt_tau_s"):
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
            raise DriverConfigError(f"{prefix}.{name}", f"must be > 0, got {v!r}")
    if not 0.0 < cfg.hover_thrust_normalised < 1.0:
        raise DriverConfigError(f"{prefix}.hover_thrust_normalised",
                                f"must be in (0, 1), got {cfg.hover_thrust_normalised!r}")
    if not isinstance(cfg.command_retries, int) or cfg.command_retries < 0:
        raise DriverConfigError(
            f"{prefix}.command_retries", f"must be an integer >= 0, got {cfg.command_retries!r}"
        )
    if cfg.mocap_message not in ("auto", "vision_position_estimate", "odometry"):
        raise DriverConfigError(f"{prefix}.mocap_message", "must be 'auto', "
                                f"'vision_position_estimate' or 'odometry', got {cfg.mocap_message!r}")
    for name, problem in cfg.plausibility.problems():
        raise DriverConfigError(f"{prefix}.plausibility.{name}", problem)
    rates: dict[int, float] = {}
    for name, hz in cfg.message_rates_hz.items():
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{str(name).upper()}", None)
        if msg_id is None:
            raise DriverConfigError(f"{prefix}.message_rates_hz.{name}", "unknown MAVLink message name")
        if not isinstance(hz, (int, float)) or not math.isfinite(hz):
            raise DriverConfigError(f"{prefix}.message_rates_hz.{name}", f"rate must be a number, got {hz!r}")
        rates[int(msg_id)] = float(hz)
    return flavour, ep, rates


class _Parser(mavlink.MAVLink):
    """pymavlink's MAVLink 2 parser with a signature check that one bad frame cannot poison.

    pymavlink 2.4 stores a stream's timestamp *before* it compares the signature, and the
    13-byte signature block lies outside the frame CRC. So one signed frame whose timestamp
    bytes were corrupted on the wire (or forged) moved the stream's timestamp ahead, and
    every genuine frame after it was refused as a replay: the link went dead (found by
    tests/test_fuzz_decoders.py). Here the 48-bit SHA-256 signature is checked first, then
    the timestamp (newer than the stream's last one; a new stream may be at most one
    minute behind our own timestamp), and the timestamps are recorded only for a frame
    whose signature matched.


    Refusals are counted by reason in ``refused`` ('unsigned', 'bad_signature',
    'replayed'); a badly signed frame is refused even when unsigned frames are allowed
    (pymavlink's ``allow_unsigned_callback`` would let it through).
    """

    allow_unsigned = False
    _signed_frame = False

    def setup_refusals(self) -> None:
        self.refused: dict[str, int] = {"unsigned": 0, "bad_signature": 0, "replayed": 0}

    def _refuse(self, reason: str) -> bool:
        self.refused[reason] += 1
        return False

    def allow_unsigned_frame(self, _mav: Any, _msg_id: int) -> bool:
        """pymavlink asks this for an unsigned frame and for one whose signature failed."""
        if self._signed_frame:  # a failed signature: never accepted
            self._signed_frame = False
            return False
        if not self.allow_unsigned:
            self.refused["unsigned"] += 1
        return self.allow_unsigned

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        key = signing.secret_key
        self._signed_frame = True
        if key is None or len(msgbuf) < 13:
            return self._refuse("bad_signature")
        block = bytes(msgbuf[-13:])  # link id (1), timestamp (6, 10 us units), signature (6)
        link_id, stamp = block[0], int.from_bytes(block[1:7], "little")
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, block[7:]):
            return self._refuse("bad_signature")
        if last is not None:
            if stamp <= last:
                return self._refuse("replayed")  # replayed or reordered
        elif stamp + 60 * 100_000 < signing.timestamp:
            return self._refuse("replayed")  # a new stream more than one minute behind us
        self._signed_frame = False
        signing.stream_timestamps[stream] = stamp
        signing.timestamp = max(signing.timestamp, stamp)
        return True


class _Writer:
    """File-like object pymavlink's ``MAVLink.send`` writes packed frames to."""

    __slots__ = ("owner",)

    def __init__(self, owner: MavlinkAutopilot) -> None:
        self.owner = owner

    def write(self, buf: bytes | bytearray) -> None:
        self.owner._write(bytes(buf))


class MavlinkAutopilot(AsyncDevice):
    """`Autopilot` backend speaking MAVLink 2 to PX4 or ArduPilot.

    ``healthy`` is asked before every companion heartbeat (default: always healthy);
    ``clock`` is the monotonic clock of the stamps [s]. ``field_prefix`` names the
    profile section in DriverConfigError messages.
    """

    def __init__(
        self,
        config: MavlinkConfig,
        *,
        field_prefix: str = "autopilot",
        healthy: Callable[[], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.field_prefix = field_prefix
        flavour, endpoint, rates = _validate(config, field_prefix)
        self.flavour: Flavour = flavour
        self._endpoint = endpoint
        self._rates = rates
        self._healthy = healthy if healthy is not None else (lambda: True)
        self._clock = clock
        self._errors = ErrorCounter()
        self._thrust = ThrustMap(ThrustMapParams(
            mass_kg=config.mass_kg, hover_normalised=config.hover_thrust_normalised,
            max_thrust_n=config.max_thrust_n, tau_s=config.thrust_adapt_tau_s,
        ))
        self._mav = _Parser(_Writer(self), srcSystem=config.system_id,
                            srcComponent=config.companion_component_id)
        self._mav.robust_parsing = True
        self._mav.setup_refusals()
        self._gate = PlausibilityGate(config.plausibility)
        if config.signing_key_file is not None:
            key = load_signing_key(config.signing_key_file, f"{field_prefix}.signing_key_file")
            self.setup_signing(key, allow_unsigned=config.signing_allow_unsigned,
                               link_id=config.signing_link_id)
        self._transport: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._t_open = self._clock()
        self._reset_state()

    # ---- state ------------------------------------------------------------------------

    def _reset_state(self) -> None:
        self._last_hb_s: float | None = None
        self._link_was_ok = False
        self._armed = False
        self._custom_mode = 0
        self._mode = FlightMode.UNKNOWN
        self._battery_v = float("nan")
        self._battery_rem = float("nan")
        self._status_text = ""
        self._att: tuple[float, float, float] | None = None
        self._rate = (0.0, 0.0, 0.0)
        self._pos: tuple[float, float, float] | None = None
        self._vel = (0.0, 0.0, 0.0)
        self._state: VehicleState | None = None
        self._seq = 0
        self._att_seq = 0  # ATTITUDE* samples received (VehicleState.attitude_seq)
        self._pos_seq = 0  # LOCAL_POSITION_NED / ODOMETRY positions received
        self._ack_waiters: dict[int, asyncio.Future[tuple[int, int]]] = {}
        self._param_waiters: dict[str, list[asyncio.Future[float]]] = {}
        self._params: dict[str, float] = {}
        self._status_waiters: list[tuple[Callable[[], bool], asyncio.Future[None]]] = []
        self._tele_queues: set[asyncio.Queue[VehicleState | None]] = set()
        self._text_queues: set[asyncio.Queue[StatusText | None]] = set()
        self._text_chunks: dict[int, list[str]] = {}
        self._sp_run_start: float | None = None
        self._sp_last: float | None = None
        self._last_u = 0.0
        self._adapt_last: float | None = None
        self._cmd_lock: asyncio.Lock | None = None
        self._link_event: asyncio.Event | None = None
        self._heartbeat_autopilot: int | None = None  # HEARTBEAT.autopilot of the autopilot
        self._flavour_problem = ""  # set when that is not the profile's flavour
        self._system_status = mavlink.MAV_STATE_UNINIT
        self._requested_mode: int | None = None  # custom_mode the companion last asked for
        self._decision = ""  # AutopilotStatus.autopilot_decision
        self._recent_texts: deque[StatusText] = deque(maxlen=32)
        self._last_rx_s = -math.inf  # when a message of the autopilot was last handled
        self._catching_up = False
        self._seen: set[str] = set()  # message types received from the autopilot
        self._gps: tuple[int, int] | None = None  # GPS_RAW_INT fix_type, satellites_visible
        self._commanded = CommandedState()
        self._foreign_frames = 0
        self._unbound_frames = 0
        self._setpoints_sent = 0
        self._write_ok = False
        self._gate.reset()

    # ---- signing ----------------------------------------------------------------------

    def setup_signing(self, key: bytes, *, allow_unsigned: bool = False, link_id: int = 0,
                      sign_outgoing: bool = True) -> None:
        """Enable MAVLink 2 signing with a 32-byte key (pymavlink's signing state).

        Outgoing frames carry the 13-byte signature trailer; incoming unsigned frames are
        refused (counted as 'signature') unless ``allow_unsigned``; badly signed and
        replayed ones always are (``link_status()`` counts them by reason).
        """
        if len(key) != 32:
            raise DriverConfigError(f"{self.field_prefix}.signing_key_file",
                                    f"key must be 32 bytes, got {len(key)}")
        s = self._mav.signing
        s.secret_key = bytes(key)
        s.sign_outgoing = sign_outgoing
        s.link_id = link_id
        self._mav.allow_unsigned = allow_unsigned
        s.allow_unsigned_callback = self._mav.allow_unsigned_frame
        s.timestamp = int((max(time.time(), _SIGNING_EPOCH_UNIX_S) - _SIGNING_EPOCH_UNIX_S) * 100_000)

    # ---- lifecycle --------------------------------------------------------------------

    async def _open(self) -> None:
        self._reset_state()
        self._cmd_lock = asyncio.Lock()
        self._link_event = asyncio.Event()
        self._t_open = self._clock()
        transport = make_transport(self._endpoint, f"{self.field_prefix}.url")
        await transport.open(self._on_transport_bytes, self._errors.count)
        self._transport = transport
        self._tasks = [
            asyncio.create_task(self._heartbeat_loop(), name="mavlink-heartbeat"),
            asyncio.create_task(self._watchdog_loop(), name="mavlink-watchdog"),
        ]

    async def _close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        if self._transport is not None:
            await self._transport.close()
            self._transport = None
        for fut in list(self._ack_waiters.values()):
            fut.cancel()
        for waiters in self._param_waiters.values():
            for pf in waiters:
                pf.cancel()
        for _, sf in self._status_waiters:
            sf.cancel()
        for q in self._tele_queues:
            _put_drop_oldest(q, None)
        for tq in self._text_queues:
            _put_drop_oldest(tq, None)

    def poll(self) -> int:
        """Handle every datagram waiting on a UDP link now, not when the event loop next
        looks (a lockstep simulation decides when bytes arrive); returns how many. Other
        links: 0 (their bytes arrive on the event loop)."""
        poll = getattr(self._transport, "poll", None)
        return int(poll()) if poll is not None else 0

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Local (host, port) of a UDP link, else None."""
        return getattr(self._transport, "local_address", None)

    # ---- receive path (pure core) -----------------------------------------------------

    def _on_transport_bytes(self, data: bytes) -> None:
        self.receive_bytes(data, datagram=bool(getattr(self._transport, "datagram", True)))

    def receive_bytes(self, data: bytes, *, datagram: bool = True) -> int:
        """Feed received bytes to the parser; returns how many valid messages were handled.

        Never raises for bad input: garbage, bad CRC, bad signatures, unknown ids, (for
        datagrams) a frame truncated at the end of the datagram, and valid frames whose
        position, attitude or rates are not finite (``invalid_value``: refused, the state
        keeps its previous values) are counted in health().
        """
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data)
        except Exception as e:  # robust_parsing should make this unreachable; never raise
            self._errors.count("decode", str(e))
            self._reset_parser()
            return 0
        n = 0
        for m in msgs or ():
            try:
                if self._handle(m):
                    n += 1
            except Exception as e:  # a malformed field must not kill the receive path
                self._errors.count("decode", f"{m.get_type()}: {e}")
        if datagram and mav.buf_len() > 0:
            self._errors.count("truncated", f"{mav.buf_len()} bytes left at end of datagram")
            self._reset_parser()
        return n

    def _reset_parser(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _handle(self, m: Any) -> bool:
        t = m.get_type()
        if t == "BAD_DATA":
            reason = str(getattr(m, "reason", ""))
            if "signature" in reason:
                kind = "signature"
            elif "CRC" in reason:
                kind = "crc"
            else:
                kind = "decode"
            self._errors.count(kind, reason)
            return False
        if t.startswith("UNKNOWN_"):
            self._errors.count("unknown_id", t)
            return False
        cfg = self.config
        if m.get_srcSystem() != cfg.system_id or m.get_srcComponent() != cfg.component_id:
            self._foreign_frames += 1  # another system/component on the bus (GCS, camera, forger)
            return False
        tr = self._transport
        if tr is not None and getattr(tr, "bindable", False) and tr.peer is None:
            # a listening link answers nobody until the autopilot's first valid heartbeat
            # binds it to that heartbeat's sender; nothing else is believed before
            if t != "HEARTBEAT" or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                self._unbound_frames += 1
                return False
            tr.bind_peer()
        self._last_rx_s = self._clock()
        self._seen.add(t)
        handler = _HANDLERS.get(t)
        if handler is None:
            return True
        handler(self, m)
        return True

    def _on_heartbeat(self, m: Any) -> None:
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        autopilot = int(m.autopilot)
        detected = _AUTOPILOT_FLAVOUR.get(autopilot)
        if detected is not self.flavour and autopilot != self._heartbeat_autopilot:
            self._flavour_problem = (
                f"the profile's flavour is '{self.flavour.value}' but the autopilot's HEARTBEAT "
                f"says {_autopilot_name(autopilot)}"
                + (f": set {self.field_prefix}.flavour: {detected.value}" if detected else ""))
            self._errors.count("flavour_mismatch", self._flavour_problem)
        elif detected is self.flavour:
            self._flavour_problem = ""
        self._heartbeat_autopilot = autopilot
        self._last_hb_s = self._clock()
        previous = self._custom_mode
        self._armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self._custom_mode = int(m.custom_mode)
        self._system_status = int(m.system_status)
        # decoded with the numbering of the autopilot that is there (the status tells the truth)
        self._mode = decode_mode(detected or self.flavour, self._custom_mode)
        self._judge_mode_change(previous, detected or self.flavour)
        if self._link_event is not None:
            self._link_event.set()
        self._check_status_waiters()

    def _judge_mode_change(self, previous: int, flavour: Flavour) -> None:
        """Set or clear ``autopilot_decision``: armed, and the mode changed to one the
        companion did not ask for (PX4 AUTO.TAKEOFF -> AUTO.LOITER is its own plan)."""
        now = self._custom_mode
        requested = self._requested_mode
        if not self._armed or now == requested:
            self._decision = ""
            return
        if now == previous or requested is None:
            return
        if (flavour is Flavour.PX4 and requested == _PX4_TAKEOFF and previous == _PX4_TAKEOFF
                and now == _PX4_LOITER):
            self._requested_mode = now  # the takeoff is done: PX4 holds, as asked
            return
        status = self._system_status
        why = (" (failsafe: system status "
               f"{mavlink.enums['MAV_STATE'][status].name.removeprefix('MAV_STATE_')})"
               if status in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY) else "")
        self._decision = (f"{mode_name(flavour, now)}: the autopilot left "
                          f"{mode_name(flavour, previous)} by itself{why}")

    def _refuse(self, name: str, values: tuple[float, ...]) -> bool:
        """True (and count ``invalid_value``) if a telemetry frame carries a non-finite value.

        A valid-CRC frame with NaN/inf position, attitude or rates is refused whole: the
        state keeps its previous values (and ages), so a NaN never reaches the controllers.
        """
        if all(math.isfinite(v) for v in values):
            return False
        self._errors.count("invalid_value", f"{name} with a non-finite field refused")
        return True

    def _implausible(self, reason: str) -> bool:
        """True (and count ``implausible``) if the plausibility gate refused a sample."""
        if not reason:
            return False
        self._errors.count("implausible", reason)
        return True

    def _on_attitude(self, m: Any) -> None:
        att = (float(m.roll), float(m.pitch), float(m.yaw))
        rate = (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed))
        if self._refuse("ATTITUDE", att + rate):
            return
        att_flu, rate_flu = frames.euler_frd_to_flu(att), frames.rate_frd_to_flu(rate)
        if self._implausible(self._gate.check_attitude(self._clock(), att_flu, rate_flu,
                                                       stamp_s=m.time_boot_ms * 1e-3)):
            return
        self._att = att_flu
        self._rate = rate_flu
        self._att_seq += 1
        self._emit_state()

    def _on_attitude_quaternion(self, m: Any) -> None:
        q_frd = (float(m.q1), float(m.q2), float(m.q3), float(m.q4))
        rate = (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed))
        if self._refuse("ATTITUDE_QUATERNION", q_frd + rate):
            return
        if frames.quaternion_norm(q_frd) <= 0.5:  # zero or degenerate: not a rotation
            self._errors.count("invalid_value", "ATTITUDE_QUATERNION that is no rotation refused")
            return
        att_flu = frames.euler_from_quaternion(frames.quaternion_frd_to_flu(q_frd))
        rate_flu = frames.rate_frd_to_flu(rate)
        if self._implausible(self._gate.check_attitude(self._clock(), att_flu, rate_flu,
                                                       stamp_s=m.time_boot_ms * 1e-3)):
            return
        self._att = att_flu
        self._rate = rate_flu
        self._att_seq += 1
        self._emit_state()

    def _on_local_position(self, m: Any) -> None:
        pos = (float(m.x), float(m.y), float(m.z))
        vel = (float(m.vx), float(m.vy), float(m.vz))
        if self._refuse("LOCAL_POSITION_NED", pos + vel):
            return
        pos_w, vel_w = frames.ned_to_zup(pos), frames.ned_to_zup(vel)
        if self._implausible(self._gate.check_position(self._clock(), pos_w, vel_w,
                                                       stamp_s=m.time_boot_ms * 1e-3)):
            return
        self._pos = pos_w
        self._vel = vel_w
        self._pos_seq += 1
        self._emit_state()

    def _on_odometry(self, m: Any) -> None:
        # MAVLink: NaN velocity, rates or q[0] mean "unknown" and leave that part unchanged;
        # a position in a local frame must be finite, or the whole frame is refused.
        q_frd = tuple(float(c) for c in m.q)
        pos: tuple[float, float, float] | None = None
        if m.frame_id in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
            pos = (float(m.x), float(m.y), float(m.z))
            if self._refuse("ODOMETRY", pos):
                return
        q_ok = all(math.isfinite(c) for c in q_frd) and frames.quaternion_norm(q_frd) > 0.5
        v = (float(m.vx), float(m.vy), float(m.vz))
        v_ok = all(math.isfinite(c) for c in v)
        if v_ok and m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
            if not q_ok:  # a body-frame velocity cannot be rotated without the attitude
                self._errors.count("invalid_value", "ODOMETRY body velocity without a valid attitude")
                v_ok = False
            else:
                n = frames.quaternion_norm(q_frd)
                v = frames.rotate_vector(tuple(c / n for c in q_frd), v)
                v_ok = all(math.isfinite(c) for c in v)
        w = (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed))
        w_ok = all(math.isfinite(c) for c in w)
        now = self._clock()
        if (pos is not None or v_ok) and self._implausible(self._gate.check_position(
                now, None if pos is None else frames.ned_to_zup(pos),
                frames.ned_to_zup(v) if v_ok else None)):
            return  # the whole frame: one forged part discredits the rest
        if q_ok and self._implausible(self._gate.check_attitude(
                now, frames.euler_from_quaternion(frames.quaternion_frd_to_flu(q_frd)),
                frames.rate_frd_to_flu(w) if w_ok else (0.0, 0.0, 0.0), has_rate=w_ok)):
            return
        if pos is not None:
            self._pos = frames.ned_to_zup(pos)
            self._pos_seq += 1
        if v_ok:
            self._vel = frames.ned_to_zup(v)
        if q_ok:
            self._att = frames.euler_from_quaternion(frames.quaternion_frd_to_flu(q_frd))
            self._att_seq += 1
        if w_ok:
            self._rate = frames.rate_frd_to_flu(w)
        self._emit_state()

    def _on_sys_status(self, m: Any) -> None:
        self._battery_v = m.voltage_battery / 1000.0 if m.voltage_battery != 0xFFFF else float("nan")
        self._battery_rem = m.battery_remaining / 100.0 if m.battery_remaining >= 0 else float("nan")

    def _on_statustext(self, m: Any) -> None:
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
        text = text.rstrip("\x00")
        msg_id = int(getattr(m, "id", 0))
        if msg_id != 0:  # chunked text: chunk_seq 0, 1, ... until a short (final) chunk
            assembled = self._assemble_text(msg_id, int(getattr(m, "chunk_seq", 0)), text)
            if assembled is None:
                return
            text = assembled
        self._publish_text(StatusText(self._clock(), int(m.severity), text))

    def _publish_text(self, st: StatusText) -> None:
        self._status_text = st.text
        self._recent_texts.append(st)
        for q in self._text_queues:
            if _put_drop_oldest(q, st):
                self._errors.count("dropped", "status_texts() consumer too slow")

    def _on_event(self, m: Any) -> None:
        # PX4 reports arming and mode refusals as events (libevents over MAVLink EVENT):
        # an id (component << 24 | sub id) and packed arguments, the text being in the
        # autopilot's event metadata. Shown with its id; log_levels' low 4 bits are the
        # external log level, numbered as MAV_SEVERITY.
        args = bytes(m.arguments).rstrip(b"\x00")
        text = f"PX4 event {int(m.id):#010x}" + (f" args {args.hex()}" if args else "")
        self._publish_text(StatusText(self._clock(), int(m.log_levels) & 0x0F, text))

    def _on_gps_raw(self, m: Any) -> None:
        self._gps = (int(m.fix_type), int(m.satellites_visible))

    def _assemble_text(self, msg_id: int, chunk_seq: int, text: str) -> str | None:
        """Collect the chunks of one long STATUSTEXT; the whole text once its last chunk came.

        Chunks must arrive in order (``chunk_seq`` 0, 1, ...); a gap or a repeated id
        discards the incomplete text (counted ``statustext_lost``). At most
        ``_MAX_TEXT_ASSEMBLIES`` texts are collected at once (the oldest is discarded), and
        ``chunk_seq`` is one byte, so a lost last chunk cannot make the buffers grow.
        """
        chunks = self._text_chunks
        parts = chunks.get(msg_id)
        if chunk_seq == 0:
            if parts is not None:
                self._errors.count("statustext_lost", f"STATUSTEXT id {msg_id} restarted")
                del chunks[msg_id]
            while len(chunks) >= _MAX_TEXT_ASSEMBLIES:
                oldest = next(iter(chunks))
                del chunks[oldest]
                self._errors.count("statustext_lost", f"STATUSTEXT id {oldest} never completed")
            parts = chunks[msg_id] = []
        elif parts is None or len(parts) != chunk_seq:
            chunks.pop(msg_id, None)
            self._errors.count("statustext_lost", f"STATUSTEXT id {msg_id}: chunk {chunk_seq} out of order")
            return None
        parts.append(text)
        if len(text) == 50:  # full chunk: more follow
            return None
        del chunks[msg_id]
        return "".join(parts)

    def _on_command_ack(self, m: Any) -> None:
        if m.target_system not in (0, self.config.system_id) or m.target_component not in (
            0, self.config.companion_component_id
        ):
            return
        fut = self._ack_waiters.get(int(m.command))
        if fut is not None and not fut.done():
            fut.set_result((int(m.result), int(m.progress)))

    def _on_timesync(self, m: Any) -> None:
        # PX4 estimates the companion's clock offset with TIMESYNC (and maps the usec
        # stamps of VISION_POSITION_ESTIMATE / ODOMETRY with it): answer its requests
        # with our clock in ns, the clock of our mocap stamps.
        if m.tc1 == 0:
            self._send(self._mav.timesync_encode(int(self._clock() * 1e9), int(m.ts1)))

    def _on_param_value(self, m: Any) -> None:
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        self._params[name] = float(m.param_value)
        for fut in self._param_waiters.pop(name, []):
            if not fut.done():
                fut.set_result(float(m.param_value))

    def _emit_state(self) -> None:
        if self._att is None or self._pos is None:
            return
        st = VehicleState(self._clock(), self._seq, self._pos, self._vel, self._att, self._rate,
                          self._att_seq, self._pos_seq)
        self._seq += 1
        self._state = st
        for q in self._tele_queues:
            if _put_drop_oldest(q, st):
                self._errors.count("dropped", "telemetry() consumer too slow")

    # ---- send path --------------------------------------------------------------------

    def _write(self, buf: bytes) -> None:
        t = self._transport
        self._write_ok = False
        if t is None or not t.connected:
            return  # nowhere to send yet (udpin before the autopilot's heartbeat, TCP down)
        if not t.send(buf):
            self._errors.count("send", "transport refused the frame")
            return
        self._write_ok = True

    def _send(self, msg: Any) -> None:
        signing = self._mav.signing
        if signing.sign_outgoing:
            # pymavlink only adds 1 per frame; keep the signing timestamp on the wall clock
            # (10 us units since 2015-01-01) so a restarted peer accepts the new stream.
            now = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000)
            if now > signing.timestamp:
                signing.timestamp = now
        self._mav.send(msg)

    def _time_boot_ms(self) -> int:
        return int((self._clock() - self._t_open) * 1000.0) & 0xFFFFFFFF

    # ---- background tasks -------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.config.heartbeat_rate_hz
        hb = self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE,
        )
        while True:
            try:
                ok = bool(self._healthy())
            except Exception as e:
                ok = False
                self._errors.count("app_unhealthy", f"healthy() raised {e!r}")
            if ok:
                self._send(hb)
            else:
                self._errors.count("app_unhealthy", "heartbeat withheld")
            await asyncio.sleep(period)

    async def _watchdog_loop(self) -> None:
        configure: asyncio.Task[None] | None = None
        try:
            while True:
                ok = self._link_ok()
                if ok and not self._link_was_ok:
                    if configure is None or configure.done():
                        configure = asyncio.create_task(self._configure(), name="mavlink-configure")
                elif not ok and self._link_was_ok:
                    self._errors.count("link_loss", "no autopilot heartbeat for "
                                       f"{self.config.heartbeat_timeout_s:.1f} s")
                    if self._link_event is not None:
                        self._link_event.clear()
                    unbind = getattr(self._transport, "unbind_peer", None)
                    if unbind is not None and self._mav.signing.secret_key is not None:
                        # signed: only the autopilot can sign the heartbeat that binds again
                        # (it or its router may come back on another port). Unsigned, the
                        # address is the autopilot's only credential: the binding stays, or
                        # a forged heartbeat during the outage would take the setpoints.
                        unbind()
                self._link_was_ok = ok
                await asyncio.sleep(0.02)
        finally:
            if configure is not None:
                configure.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await configure

    async def _configure(self) -> None:
        """After (re)connection: request message rates; ArduPilot: read GUID_OPTIONS."""
        for msg_id, hz in self._rates.items():
            interval_us = 1e6 / hz if hz > 0 else -1.0
            try:
                await self._command(f"SET_MESSAGE_INTERVAL({msg_id})",
                                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                    (float(msg_id), interval_us, 0, 0, 0, 0, 0))
            except (CommandRejectedError, CommandTimeoutError) as e:
                self._errors.count("configure", str(e))
        if self.flavour is Flavour.ARDUPILOT:
            try:
                await self.read_param("GUID_OPTIONS")
            except CommandTimeoutError as e:
                self._errors.count("configure", str(e))

    # ---- status -----------------------------------------------------------------------

    def _heartbeat_fresh(self) -> bool:
        return (self._is_open and self._last_hb_s is not None
                and self._clock() - self._last_hb_s < self.config.heartbeat_timeout_s)

    def _link_ok(self) -> bool:
        if not self._heartbeat_fresh() and self._last_hb_s is not None:
            self._catch_up()  # a stall of ours is no link loss: read what is queued first
        return self._heartbeat_fresh()

    def _catch_up(self) -> None:
        """Handle the datagrams that queued on the socket while this process did not run."""
        if self._catching_up or self._transport is None:
            return
        self._catching_up = True
        try:
            self.poll()
        finally:
            self._catching_up = False

    def latest_state(self) -> VehicleState | None:
        """Newest platform state (world z-up, FLU), or None before position+attitude.

        After a stall of this process (nothing handled for 20 ms) the datagrams queued on
        a UDP link are read first, so the state is the newest the autopilot sent."""
        if self._clock() - self._last_rx_s > _CATCH_UP_AFTER_S:
            self._catch_up()
        return self._state

    def status(self) -> AutopilotStatus:
        """Armed/mode/battery/link status; link_ok is computed from the heartbeat age."""
        return AutopilotStatus(
            stamp_s=self._last_hb_s if self._last_hb_s is not None else self._clock(),
            armed=self._armed, mode=self._mode, battery_v=self._battery_v,
            battery_remaining=self._battery_rem, link_ok=self._link_ok(),
            status_text=self._status_text, mode_name=self.mode_name(),
            autopilot_decision=self._decision,
        )

    def health(self) -> DeviceHealth:
        age = self._clock() - self._state.stamp_s if self._state is not None else float("inf")
        return DeviceHealth(
            connected=self._link_ok(), last_sample_age_s=age, samples=self._seq,
            error_counts=self._errors.snapshot(),
            detail=(f"mode={self.mode_name()} hover_u={self._thrust.hover_normalised:.3f}"
                    + (f" last_error={self._errors.last_error}" if self._errors.last_error else "")),
        )

    def link_status(self) -> LinkStatus:
        """The link's binding and what it refused (see :class:`LinkStatus`)."""
        t = self._transport
        refused = self._mav.refused
        g = self._gate
        return LinkStatus(
            bound_peer=getattr(t, "peer", None),
            stranger_datagrams=int(getattr(t, "stranger_datagrams", 0)),
            foreign_frames=self._foreign_frames, unbound_frames=self._unbound_frames,
            unsigned=refused["unsigned"], bad_signature=refused["bad_signature"],
            replayed=refused["replayed"], implausible=g.rejected, implausible_run=g.run,
            implausible_attitude=g.rejected_attitude, implausible_position=g.rejected_position,
            setpoints_sent=self._setpoints_sent, last_implausible=g.last_reason,
        )

    def mode_name(self) -> str:
        """The autopilot's own name of its current mode, e.g. 'AUTO.LOITER'."""
        return mode_name(self.detected_flavour or self.flavour, self._custom_mode)

    @property
    def detected_flavour(self) -> Flavour | None:
        """The autopilot its HEARTBEAT names (None before one, or for another autopilot)."""
        if self._heartbeat_autopilot is None:
            return None
        return _AUTOPILOT_FLAVOUR.get(self._heartbeat_autopilot)

    @property
    def flavour_problem(self) -> str:
        """Why the autopilot is not the profile's flavour ('' when it is, or not known yet)."""
        return self._flavour_problem

    def link_report(self) -> dict[str, Any]:
        """What has arrived from the autopilot so far (for the preflight's waiting line):
        heartbeat, attitude, local position, GPS fix (fix_type, satellites) if streamed."""
        return {
            "heartbeat": self._last_hb_s is not None,
            "heartbeat_autopilot": (None if self._heartbeat_autopilot is None
                                    else _autopilot_name(self._heartbeat_autopilot)),
            "attitude": self._att is not None,
            "local_position": self._pos is not None,
            "gps": self._gps,
            "system_status": self._system_status,
            "seen": sorted(self._seen),
        }

    def recent_texts(self) -> list[StatusText]:
        """The last STATUSTEXTs and PX4 EVENTs received, oldest first."""
        return list(self._recent_texts)

    @property
    def hover_thrust_normalised(self) -> float:
        """Current hover-thrust estimate of the thrust map [-]."""
        return self._thrust.hover_normalised

    @property
    def thrust_map(self) -> ThrustMap:
        """The thrust map in use."""
        return self._thrust

    @property
    def params(self) -> Mapping[str, float]:
        """Parameters read so far (PARAM_VALUE), by name."""
        return MappingProxyType(self._params)

    def telemetry(self) -> AsyncIterator[VehicleState]:
        """Every new VehicleState as it arrives (a slow consumer loses the oldest ones)."""
        return self._subscribe(self._tele_queues, 256)

    def status_texts(self) -> AsyncIterator[StatusText]:
        """Every STATUSTEXT from the autopilot as it arrives."""
        return self._subscribe(self._text_queues, 64)

    async def _subscribe(self, queues: set[asyncio.Queue[_T | None]], maxsize: int) -> AsyncIterator[_T]:
        q: asyncio.Queue[_T | None] = asyncio.Queue(maxsize=maxsize)
        queues.add(q)
        try:
            while self._is_open:
                item = await q.get()
                if item is None:
                    return
                yield item
        finally:
            queues.discard(q)

    # ---- setpoints --------------------------------------------------------------------

    def _guid_options_refusal(self) -> str | None:
        v = self._params.get("GUID_OPTIONS")
        if v is None:
            return None
        if round(v) & GUID_OPTIONS_THRUST_AS_THRUST:
            return None
        return (f"ArduPilot GUID_OPTIONS={round(v)} lacks bit 3 (value 8, "
                "SetAttitudeTarget_ThrustAsThrust): SET_ATTITUDE_TARGET thrust would be read "
                "as a climb rate (0.5 = hold), not as thrust. Set GUID_OPTIONS |= 8 on the "
                "autopilot and reconnect.")

    def send_attitude_target(self, setpoint: AttitudeSetpoint) -> None:
        """Send one SET_ATTITUDE_TARGET (quaternion NED->FRD + normalised thrust).

        Also the offboard keep-alive. A non-finite setpoint is not sent (counted as
        'bad_setpoint'), which lets the autopilot's setpoint-loss failsafe act; neither is
        one ArduPilot would read as a climb rate (GUID_OPTIONS bit 3 clear: counted as
        'refused_setpoint'; set_mode(OFFBOARD) and the preflight refuse that autopilot).
        """
        self._require_open()
        if self.flavour is Flavour.ARDUPILOT:
            refusal = self._guid_options_refusal()
            if refusal is not None:  # counted, never raised from the control loop
                self._errors.count("refused_setpoint", refusal)
                return
        vals = (*setpoint.attitude_rad, *setpoint.body_rate_rad_s, setpoint.thrust_n)
        if not all(math.isfinite(v) for v in vals):
            self._errors.count("bad_setpoint", f"non-finite attitude setpoint {setpoint}")
            return
        e_frd = frames.euler_flu_to_frd(setpoint.attitude_rad)
        q = frames.quaternion_from_euler(*e_frd)
        rates = frames.rate_flu_to_frd(setpoint.body_rate_rad_s)
        # ArduPilot wants the three rate bits all set or all clear; PX4 accepts both.
        mask = 0 if any(r != 0.0 for r in rates) else (
            mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
        )
        u = self._thrust.to_normalised(setpoint.thrust_n)
        cfg = self.config
        self._send(self._mav.set_attitude_target_encode(
            self._time_boot_ms(), cfg.system_id, cfg.component_id, mask, q,
            rates[0], rates[1], rates[2], u,
        ))
        if self._write_ok:
            self._setpoints_sent += 1
        now = self._clock()
        gap_limit = 1.0 / cfg.offboard_min_rate_hz
        if self._sp_last is None or now - self._sp_last > gap_limit:
            self._sp_run_start = now
        self._sp_last = now
        self._last_u = u
        if cfg.thrust_adapt:
            self._maybe_adapt(now, u)

    def _maybe_adapt(self, now: float, u: float) -> None:
        st = self._state
        ok = (st is not None and self._armed and self._mode is FlightMode.OFFBOARD
              and now - st.stamp_s < 0.2 and abs(st.velocity_m_s[2]) < 0.2
              and abs(st.attitude_rad[0]) < 0.17 and abs(st.attitude_rad[1]) < 0.17
              and st.position_m[2] > self.config.thrust_adapt_min_altitude_m)
        if not ok or st is None:
            self._adapt_last = None
            return
        if self._adapt_last is not None:
            self._thrust.update_hover(u, st.attitude_rad[0], st.attitude_rad[1],
                                      min(0.1, now - self._adapt_last))
        self._adapt_last = now

    def setpoint_stream_s(self) -> float:
        """How long setpoints have streamed without a gap above 1/offboard_min_rate_hz [s]."""
        if self._sp_last is None or self._sp_run_start is None:
            return 0.0
        if self._clock() - self._sp_last > 1.0 / self.config.offboard_min_rate_hz:
            return 0.0
        return self._sp_last - self._sp_run_start

    def send_thrust_torque(self, setpoint: ThrustTorqueSetpoint) -> None:
        """Not available over MAVLink: always raises UnsupportedCommandError."""
        raise UnsupportedCommandError(
            "thrust/torque setpoints are not accepted over MAVLink: PX4 >= 1.14 removed "
            "SET_ACTUATOR_CONTROL_TARGET (only its uXRCE-DDS bridge takes them) and ArduPilot "
            "has no such input; use the 'attitude' output mode (send_attitude_target)"
        )

    def send_mocap_pose(self, pose: MocapPose) -> None:
        """Send an external pose (world z-up) as VISION_POSITION_ESTIMATE or ODOMETRY (FRD)."""
        self._require_open()
        p = frames.zup_to_ned(pose.position_m)
        e = frames.euler_flu_to_frd(pose.attitude_rad)
        usec = max(0, int(pose.stamp_s * 1e6))
        kind = self.config.mocap_message
        if kind == "auto":
            kind = "vision_position_estimate" if self.flavour is Flavour.PX4 else "odometry"
        nan = float("nan")
        if kind == "vision_position_estimate":
            cov = [nan] + [0.0] * 20
            self._send(self._mav.vision_position_estimate_encode(usec, *p, *e, cov, 0))
        else:
            q = frames.quaternion_from_euler(*e)
            cov = [nan] + [0.0] * 20
            self._send(self._mav.odometry_encode(
                usec, mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD, p[0], p[1], p[2],
                q, nan, nan, nan, nan, nan, nan, cov, cov, 0,
                mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100,
            ))

    # ---- commands ---------------------------------------------------------------------

    async def _wait_link(self) -> None:
        self._check_flavour()
        if self._link_ok():
            self._check_flavour()
            return
        assert self._link_event is not None
        try:
            await asyncio.wait_for(self._link_event.wait(), self.config.heartbeat_timeout_s)
        except TimeoutError:
            raise LinkLostError(f"no heartbeat from system {self.config.system_id} "
                                f"component {self.config.component_id}") from None
        if not self._link_ok():
            raise LinkLostError("autopilot link is down")
        self._check_flavour()

    def _check_flavour(self) -> None:
        if self._flavour_problem:
            raise FlavourMismatchError(f"{self.field_prefix}.flavour", self._flavour_problem)

    async def _command(self, name: str, command: int, params: tuple[float, ...]) -> None:
        """COMMAND_LONG with retries; returns on ACCEPTED, raises on refusal or timeout."""
        self._require_open()
        assert self._cmd_lock is not None
        cfg = self.config
        loop = asyncio.get_running_loop()
        started = self._clock()
        async with self._cmd_lock:
            for attempt in range(cfg.command_retries + 1):
                fut: asyncio.Future[tuple[int, int]] = loop.create_future()
                self._ack_waiters[command] = fut
                self._send(self._mav.command_long_encode(
                    cfg.system_id, cfg.component_id, command, min(attempt, 255), *params))
                try:
                    result, _ = await asyncio.wait_for(fut, cfg.command_timeout_s)
                    while result == mavlink.MAV_RESULT_IN_PROGRESS:
                        fut = loop.create_future()
                        self._ack_waiters[command] = fut
                        result, _ = await asyncio.wait_for(fut, max(cfg.command_timeout_s, 5.0))
                except TimeoutError:
                    self._errors.count("timeout", f"{name}: no COMMAND_ACK (attempt {attempt + 1})")
                    continue
                finally:
                    self._ack_waiters.pop(command, None)
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    return
                names = mavlink.enums["MAV_RESULT"]
                res_name = names[result].name if result in names else str(result)
                self._errors.count("rejected", f"{name}: {res_name}")
                reason = await self._refusal_reason(started)
                raise CommandRejectedError(name, res_name, reason)
        raise CommandTimeoutError(f"{name}: no COMMAND_ACK after {cfg.command_retries + 1} "
                                  f"attempts of {cfg.command_timeout_s} s")

    async def _refusal_reason(self, since_s: float) -> str:
        """The autopilot's own words for a refusal: the STATUSTEXTs (ArduPilot 'PreArm: ...')
        and EVENTs (PX4's arming checks) of severity WARNING or worse since ``since_s``."""
        await asyncio.sleep(_REFUSAL_TEXT_GRACE_S)  # a text may trail the COMMAND_ACK
        texts = [t.text for t in self._recent_texts
                 if t.stamp_s >= since_s and t.severity <= _REASON_SEVERITY]
        return "autopilot says: " + " | ".join(dict.fromkeys(texts)) if texts else ""

    async def _await_status(self, name: str, predicate: Callable[[], bool]) -> None:
        if predicate():
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        entry = (predicate, fut)
        self._status_waiters.append(entry)
        timeout = self.config.mode_confirm_timeout_s
        start = self._clock()
        wall_end = time.monotonic() + _CONFIRM_WALL_FACTOR * timeout
        try:
            while not fut.done():
                left = timeout - (self._clock() - start)
                if left <= 0.0 or time.monotonic() >= wall_end:
                    self._errors.count("timeout", f"{name}: heartbeat did not confirm")
                    raise CommandTimeoutError(f"{name}: acknowledged, but the heartbeat did not show "
                                              f"it within {timeout} s")
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(asyncio.shield(fut), min(left, 0.05))
        finally:
            with contextlib.suppress(ValueError):
                self._status_waiters.remove(entry)

    def _check_status_waiters(self) -> None:
        for pred, fut in self._status_waiters:
            if not fut.done() and pred():
                fut.set_result(None)

    async def read_param(self, name: str) -> float:
        """PARAM_REQUEST_READ one parameter; returns its value (ArduPilot: C-cast float)."""
        self._require_open()
        cfg = self.config
        loop = asyncio.get_running_loop()
        for _ in range(cfg.command_retries + 1):
            fut: asyncio.Future[float] = loop.create_future()
            self._param_waiters.setdefault(name, []).append(fut)
            self._send(self._mav.param_request_read_encode(
                cfg.system_id, cfg.component_id, name.encode("ascii"), -1))
            try:
                return await asyncio.wait_for(fut, cfg.command_timeout_s)
            except TimeoutError:
                self._errors.count("timeout", f"PARAM_REQUEST_READ {name}")
        raise CommandTimeoutError(f"parameter {name}: no PARAM_VALUE after "
                                  f"{cfg.command_retries + 1} requests")

    async def set_param(
        self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32
    ) -> float:
        """PARAM_SET and wait for the PARAM_VALUE echo; returns the value the autopilot holds.

        An echo with another value is asked again (up to ``command_retries`` times) before
        it counts as a refusal: it may be the late answer to an earlier PARAM_REQUEST_READ
        of the same parameter that timed out and was sent again (seen on a loaded machine:
        the read's first answer arrived after its retry's, as the set's "echo")."""
        self._require_open()
        cfg = self.config
        loop = asyncio.get_running_loop()
        held: float | None = None
        for _ in range(cfg.command_retries + 1):
            fut: asyncio.Future[float] = loop.create_future()
            self._param_waiters.setdefault(name, []).append(fut)
            self._send(self._mav.param_set_encode(
                cfg.system_id, cfg.component_id, name.encode("ascii"), float(value), param_type))
            try:
                got = await asyncio.wait_for(fut, cfg.command_timeout_s)
            except TimeoutError:
                self._errors.count("timeout", f"PARAM_SET {name}")
                continue
            if math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
                return got
            held = got
        if held is not None:
            raise CommandRejectedError(f"PARAM_SET {name}={value}", f"autopilot holds {held}")
        raise CommandTimeoutError(f"PARAM_SET {name}: no PARAM_VALUE echo")

    def _intend(self, armed: bool | None = None, mode: FlightMode | None = None,
                modes_ok: frozenset[FlightMode] | None = None) -> CommandedState:
        """Record a request before it is sent (the heartbeat may show it before the ACK
        comes); returns the previous record, restored if the request fails."""
        before = c = self._commanded
        self._commanded = CommandedState(
            armed=c.armed if armed is None else armed,
            mode=c.mode if mode is None else mode,
            modes_ok=c.modes_ok if mode is None else (modes_ok or frozenset({mode})),
            seq=c.seq + 1,
        )
        return before

    def last_commanded(self) -> CommandedState:
        """The arm state and mode the companion last asked for (compare with ``status()``)."""
        return self._commanded

    async def arm(self) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM 1) and wait for the heartbeat's armed bit."""
        self._require_open()
        await self._wait_link()
        before = self._intend(armed=True)
        try:
            await self._command("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0))
        except BaseException:
            self._commanded = dataclasses.replace(before, seq=self._commanded.seq)
            raise
        await self._await_status("arm", lambda: self._armed)

    async def disarm(self, force: bool = False) -> None:
        """Disarm; ``force`` sends the 21196 magic (disarms in flight: the vehicle falls)."""
        self._require_open()
        await self._wait_link()
        p2 = _FORCE_DISARM_MAGIC if force else 0.0
        self._intend(armed=False)  # a refused disarm still means the companion wanted it
        await self._command("disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, p2, 0, 0, 0, 0, 0))
        await self._await_status("disarm", lambda: not self._armed)

    async def set_mode(self, mode: FlightMode) -> None:
        """Switch mode (DO_SET_MODE) and wait for the heartbeat to show it.

        PX4 OFFBOARD: refused with OffboardNotReadyError unless setpoints have streamed for
        > offboard_min_stream_s at > offboard_min_rate_hz. ArduPilot OFFBOARD (GUIDED /
        GUIDED_NOGPS): GUID_OPTIONS is read and UnsupportedCommandError raised when bit 3
        is clear (thrust would be a climb rate).
        """
        self._require_open()
        if mode is FlightMode.UNKNOWN:
            raise UnsupportedCommandError("cannot request FlightMode.UNKNOWN")
        await self._wait_link()
        name = f"set_mode({mode.name})"
        if mode is FlightMode.OFFBOARD:
            if self.flavour is Flavour.PX4:
                streamed = self.setpoint_stream_s()
                if streamed <= self.config.offboard_min_stream_s:
                    raise OffboardNotReadyError(
                        name, f"setpoints streamed for {streamed:.2f} s; PX4 needs > "
                        f"{self.config.offboard_min_stream_s} s at > "
                        f"{self.config.offboard_min_rate_hz} Hz before OFFBOARD")
            else:
                await self.read_param("GUID_OPTIONS")
                refusal = self._guid_options_refusal()
                if refusal is not None:
                    raise UnsupportedCommandError(refusal)
        req = encode_mode(self.flavour, mode, guided_nogps=self.config.ardupilot_guided_nogps)
        ok = frozenset({mode, FlightMode.LAND}) if mode is FlightMode.RETURN else None
        before = self._intend(mode=mode, modes_ok=ok)
        try:
            await self._requesting(req.custom_mode, self._command(
                name, mavlink.MAV_CMD_DO_SET_MODE, (req.param1, req.param2, req.param3, 0, 0, 0, 0)))
        except BaseException:
            self._commanded = dataclasses.replace(before, seq=self._commanded.seq)
            raise
        await self._await_status(name, lambda: self._custom_mode == req.custom_mode)

    async def _requesting(self, custom_mode: int, command: Any) -> None:
        """Run ``command`` (a mode request) with ``custom_mode`` as the mode the companion
        asked for; a refused request leaves the previous one."""
        previous = self._requested_mode
        self._requested_mode = custom_mode
        try:
            await command
        except BaseException:
            self._requested_mode = previous
            raise

    async def takeoff(self, altitude_m: float) -> None:
        """Take off to ``altitude_m`` above the take-off point [m] (vehicle must be armed).

        PX4: NAV_TAKEOFF's param7 is an AMSL altitude, so the relative altitude is set as
        MIS_TAKEOFF_ALT first and param7 left NaN (as MAVSDK does). ArduPilot (GUIDED):
        param7 is the relative altitude.
        """
        self._require_open()
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m}")
        await self._wait_link()
        nan = float("nan")
        if self.flavour is Flavour.PX4:
            await self.set_param("MIS_TAKEOFF_ALT", float(altitude_m))
            # AUTO.TAKEOFF (reads UNKNOWN), then AUTO.LOITER (HOLD) by itself
            before = self._intend(mode=FlightMode.HOLD,
                                  modes_ok=frozenset({FlightMode.UNKNOWN, FlightMode.HOLD}))
            try:
                await self._requesting(_PX4_TAKEOFF, self._command(
                    "takeoff", mavlink.MAV_CMD_NAV_TAKEOFF, (nan, 0, 0, nan, nan, nan, nan)))
            except BaseException:
                self._commanded = dataclasses.replace(before, seq=self._commanded.seq)
                raise
        else:  # ArduCopter climbs in GUIDED and stays there
            before = self._intend(mode=FlightMode.OFFBOARD)
            try:
                await self._command("takeoff", mavlink.MAV_CMD_NAV_TAKEOFF,
                                    (0, 0, 0, 0, 0, 0, float(altitude_m)))
            except BaseException:
                self._commanded = dataclasses.replace(before, seq=self._commanded.seq)
                raise

    async def land(self) -> None:
        """Land at the current position (NAV_LAND) and wait for the LAND mode to show."""
        self._require_open()
        await self._wait_link()
        nan = float("nan")
        params = (0, 0, 0, nan, nan, nan, nan) if self.flavour is Flavour.PX4 else (0, 0, 0, 0, 0, 0, 0)
        self._intend(mode=FlightMode.LAND)  # a refused land still means the companion wanted it
        await self._requesting(encode_mode(self.flavour, FlightMode.LAND).custom_mode,
                               self._command("land", mavlink.MAV_CMD_NAV_LAND, params))
        await self._await_status("land", lambda: self._mode is FlightMode.LAND or not self._armed)


def _put_drop_oldest(q: asyncio.Queue[Any], item: Any) -> bool:
    """Put without blocking; drop the oldest item when full. Returns True if one was dropped."""
    dropped = False
    if q.full():
        with contextlib.suppress(asyncio.QueueEmpty):
            q.get_nowait()
            dropped = True
    q.put_nowait(item)
    return dropped


_HANDLERS: dict[str, Callable[[MavlinkAutopilot, Any], None]] = {
    "HEARTBEAT": MavlinkAutopilot._on_heartbeat,
    "ATTITUDE": MavlinkAutopilot._on_attitude,
    "ATTITUDE_QUATERNION": MavlinkAutopilot._on_attitude_quaternion,
    "LOCAL_POSITION_NED": MavlinkAutopilot._on_local_position,
    "ODOMETRY": MavlinkAutopilot._on_odometry,
    "SYS_STATUS": MavlinkAutopilot._on_sys_status,
    "STATUSTEXT": MavlinkAutopilot._on_statustext,
    "COMMAND_ACK": MavlinkAutopilot._on_command_ack,
    "PARAM_VALUE": MavlinkAutopilot._on_param_value,
    "TIMESYNC": MavlinkAutopilot._on_timesync,
    "EVENT": MavlinkAutopilot._on_event,
    "GPS_RAW_INT": MavlinkAutopilot._on_gps_raw,
}

_PX4_TAKEOFF = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["TAKEOFF"])
_PX4_LOITER = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"])


def _autopilot_name(autopilot: int) -> str:
    """'ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA)' for a HEARTBEAT.autopilot value."""
    names = mavlink.enums["MAV_AUTOPILOT"]
    enum_name = names[autopilot].name if autopilot in names else f"MAV_AUTOPILOT {autopilot}"
    label = {mavlink.MAV_AUTOPILOT_PX4: "PX4", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
    return f"{label[autopilot]} ({enum_name})" if autopilot in label else enum_name
