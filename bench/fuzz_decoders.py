"""Long fuzz runs of every decoder (plain script, not a test): issue 5, item 4.

Each decoder runs for ``--seconds`` (or ``--runs`` inputs) in its own process and the
script prints one table row per decoder: inputs tried, crashes, hangs (one input taking
longer than ``--hang-s``, 1 s), edges covered at the start and at the end (atheris only),
seconds.

Engines:

* ``atheris`` (``pip install -e '.[fuzz]'``): coverage-guided (libFuzzer) over the drivers'
  and pymavlink's bytecode, seeded with valid frames; a crash or a hang stops that
  decoder's run and leaves the input as ``crash-*`` / ``timeout-*`` in ``--artifacts``.
* ``random``: a seeded mutator (bit flips, truncation, inserted/deleted/overwritten bytes,
  splices of valid frames and garbage) where atheris is not installed; every input is run,
  crashes and hangs are counted and the first of each is saved.

Decoders (the real receive entry points, as tests/test_fuzz_decoders.py drives them):
``mavlink`` (datagrams into ``MavlinkAutopilot.receive_bytes``), ``mavlink-stream``
(the serial/TCP path), ``mavlink-signed`` (a signing link), ``servos``
(``CanJointActuators._on_frame``), ``force`` (``CanForceSensor._on_frame``), ``mit-codec``
and ``force-codec`` (the pure codecs). A crash is any exception out of the entry point or
a broken invariant (a non-finite state, a value outside the codec's range).

Run: ``python bench/fuzz_decoders.py [--seconds 60] [--engine atheris|random]
[--decoders mavlink,servos,...]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
DECODERS = ("mavlink", "mavlink-stream", "mavlink-signed", "servos", "force", "mit-codec", "force-codec")
KEY = bytes(range(32))


# ==================================================================== targets (child side)
class _Sink:
    def write(self, _b: bytes) -> None:
        pass


def _seeds(decoder: str) -> list[bytes]:
    """Valid inputs to start from (the fuzzer's corpus)."""
    from pymavlink.dialects.v20 import common as mavlink

    from companion.drivers.can.force_codec import ForceFrameCodec, Wrench
    from companion.drivers.can.mit_codec import AK80_9, encode_command, encode_reply

    if decoder.startswith("mavlink"):
        p = mavlink.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
        if decoder == "mavlink-signed":
            p.signing.secret_key, p.signing.sign_outgoing = KEY, True
            p.signing.timestamp = int((time.time() - 1420070400) * 100_000) + 10_000_000
        nan = float("nan")
        msgs = [
            p.heartbeat_encode(2, 12, 1, 1 << 16, 3),
            p.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
            p.attitude_quaternion_encode(10, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3),
            p.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
            p.odometry_encode(0, 1, 8, 1.0, 2.0, -3.0, [1.0, 0, 0, 0], 1.0, 0, 0, 0, 0, 0.5,
                              [nan] * 21, [nan] * 21),
            p.sys_status_encode(0, 0, 0, 0, 15000, 0, 80, 0, 0, 0, 0, 0, 0),
            p.statustext_encode(4, b"x" * 50, 7, 0), p.statustext_encode(4, b"tail", 7, 1),
            p.command_ack_encode(176, 0, 0, 0, 1, 191),
            p.param_value_encode(b"GUID_OPTIONS", 8.0, 9, 1, 0),
            p.timesync_encode(0, 123),
        ]
        frames = [bytes(m.pack(p)) for m in msgs]
        return [*frames, b"".join(frames[:4])]
    if decoder in ("servos", "mit-codec"):
        frames = [encode_reply(m, 0.3, -1.0, 2.0, 35, e, AK80_9) for m in (0x21, 0x22, 0x23) for e in (0, 1)]
        frames.append(encode_command(0.1, 0.2, 5.0, 0.1, 1.0, AK80_9))
        # servo inputs: 2 bytes of arbitration id + 1 flags byte + data
        return [bytes([0, 0, 0]) + f for f in frames] if decoder == "servos" else frames
    codec = ForceFrameCodec(REPO / "config" / "can" / "robotous_rft.dbc", "arm.force")
    reading = codec.encode_reading(Wrench((1.0, -2.0, 30.0), (0.1, -0.2, 0.05), 0))
    if decoder == "force":  # sequences of (id, flags, len, data)
        return [b"".join(struct.pack(">HBB", fid, 0, len(d)) + d for fid, d in reading * 2)]
    return [bytes([i]) + d for i, (_, d) in enumerate(reading)]


def _target(decoder: str) -> Callable[[bytes], None]:
    """The entry point under test with its invariants: raises on a crash or broken rule."""
    import can

    from companion.drivers.can.bus import CanBusConfig, CanLink
    from companion.drivers.can.codec_errors import CanCodecError
    from companion.drivers.can.force_codec import ForceFrameCodec
    from companion.drivers.can.force_sensor import CanForceSensor
    from companion.drivers.can.mit_codec import (
        AK60_6,
        AK70_10,
        AK80_9,
        MitJointConfig,
        decode_command,
        decode_reply,
    )
    from companion.drivers.can.servos import CanJointActuators
    from companion.drivers.mavlink import MavlinkAutopilot, MavlinkConfig

    dbc = REPO / "config" / "can" / "robotous_rft.dbc"

    def finite(*values: float) -> None:
        if not all(math.isfinite(v) for v in values):
            raise AssertionError(f"non-finite decoded value in {values}")

    if decoder.startswith("mavlink"):
        def run_mavlink(data: bytes) -> None:
            ap = MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9"))
            if decoder == "mavlink-signed":
                ap.setup_signing(KEY, allow_unsigned=False)
            if decoder == "mavlink-stream":
                step = 1 + (data[0] % 64 if data else 0)
                for i in range(0, len(data), step):
                    ap.receive_bytes(data[i:i + step], datagram=False)
                if ap._mav.buf_len() > 280:
                    raise AssertionError(f"parser holds {ap._mav.buf_len()} bytes")
            else:
                ap.receive_bytes(data, datagram=True)
                if ap._mav.buf_len():
                    raise AssertionError("parser not reset after a datagram")
            s = ap.latest_state()
            if s is not None:
                finite(*s.position_m, *s.velocity_m_s, *s.attitude_rad, *s.body_rate_rad_s)
            if len(ap._text_chunks) > 4:
                raise AssertionError("STATUSTEXT buffers grow")
        return run_mavlink

    if decoder == "servos":
        joints = (MitJointConfig(0x21, AK80_9), MitJointConfig(0x22, AK70_10, -1, 0.5),
                  MitJointConfig(0x23, AK60_6))

        def run_servos(data: bytes) -> None:
            act = CanJointActuators(CanLink(CanBusConfig("virtual", "fuzz"), "arm.can"), joints, "arm.can")
            pos = 0
            while pos + 3 <= len(data):  # frames: id (2 bytes), flags, up to 8 data bytes
                aid = int.from_bytes(data[pos:pos + 2], "big")
                flags = data[pos + 2]
                n = flags & 0x0F
                payload = data[pos + 3:pos + 3 + min(n, 8)]
                pos += 3 + len(payload)
                msg = can.Message(arbitration_id=aid & (0x1FFFFFFF if flags & 0x10 else 0x7FF),
                                  data=payload, is_extended_id=bool(flags & 0x10),
                                  is_remote_frame=bool(flags & 0x20), is_error_frame=bool(flags & 0x40),
                                  check=False)
                act._on_frame(msg)
                for i, j in enumerate(joints):
                    if not math.isnan(act._pos[i]):
                        lim = j.limits
                        p_motor = j.direction * (act._pos[i] - j.zero_offset_rad)
                        if not (abs(p_motor) <= lim.p_max_rad + 1e-9 and abs(act._vel[i]) <= lim.v_max_rad_s
                                + 1e-9 and abs(act._tau[i]) <= lim.t_max_nm + 1e-9):
                            raise AssertionError(f"joint {i} outside its servo's range")
        return run_servos

    if decoder == "force":
        import functools

        import cantools.database

        from companion.drivers.can import force_codec

        # a fresh sensor per input, without parsing the DBC file each time (read-only database)
        cached = functools.lru_cache(maxsize=4)(cantools.database.load_file)
        force_codec.cantools.database.load_file = cached  # type: ignore[assignment]
        link = CanLink(CanBusConfig("virtual", "fuzz-f"), "arm.force")

        def run_force(data: bytes) -> None:
            sensor = CanForceSensor(link, dbc, "arm.force", axes=("+z", "+x", "+y"))  # fresh state
            pos = 0
            while pos + 4 <= len(data):  # frames: id (2), flags, length, data
                aid, flags, n = struct.unpack(">HBB", data[pos:pos + 4])
                payload = data[pos + 4:pos + 4 + min(n, 64)]
                pos += 4 + len(payload)
                msg = can.Message(arbitration_id=aid & 0x7FF, data=payload, is_extended_id=bool(flags & 1),
                                  is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4),
                                  is_fd=len(payload) > 8, check=False)
                sensor._on_frame(msg)
                s = sensor.latest()
                if s is not None:
                    finite(*s.force_n, *s.torque_nm)
                    if max(map(abs, s.force_n)) > 655.36 or max(map(abs, s.torque_nm)) > 16.52:
                        raise AssertionError(f"reading outside the DBC's range: {s}")
        return run_force

    if decoder == "mit-codec":
        def run_mit(data: bytes) -> None:
            for lim in (AK80_9, AK60_6):
                try:
                    r = decode_reply(data, lim)
                    c = decode_command(data, lim)
                except CanCodecError:
                    if len(data) == 8:
                        raise
                    continue
                finite(r.position_rad, r.velocity_rad_s, r.torque_nm, c.position_rad, c.kp, c.kd)
                if abs(r.position_rad) > lim.p_max_rad + 1e-9 or abs(c.torque_ff_nm) > lim.t_max_nm + 1e-9:
                    raise AssertionError("decoded value outside the servo's range")
        return run_mit

    codec = ForceFrameCodec(dbc, "arm.force")

    def run_force_codec(data: bytes) -> None:
        index, payload = (data[0] % 2, data[1:]) if data else (0, b"")
        try:
            values = codec.decode_frame(index, payload)
        except CanCodecError:
            return
        finite(*values.values())
        with contextlib.suppress(CanCodecError):
            code, param = codec.parse_command(payload)
            if not (0 <= code <= 255 and 0 <= param <= 255):
                raise AssertionError(f"command {code}, {param} outside one byte")
    return run_force_codec


def _mutate(rng: random.Random, seeds: list[bytes]) -> bytes:
    """One input from the seeded random mutator."""
    r = rng.random()
    if r < 0.1:
        return rng.randbytes(rng.randint(0, 300))
    b = bytearray(rng.choice(seeds))
    if r < 0.25:  # splice several seeds with garbage between
        for _ in range(rng.randint(1, 3)):
            b += rng.randbytes(rng.randint(0, 8)) + rng.choice(seeds)
    for _ in range(rng.randint(1, 6)):
        n = len(b)
        op = rng.randrange(6)
        i = rng.randrange(n) if n else 0
        if op == 0 and n:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and n:
            del b[i:]
        elif op == 2:
            b.insert(i, rng.randrange(256))
        elif op == 3 and n:
            del b[i]
        elif op == 4 and n:
            b[i] = rng.choice((0, 0xFF, 0xFD, 0xFE, 0x7F, 0x80, rng.randrange(256)))
        elif op == 5 and n:
            b[i:i] = b[i:i + rng.randint(1, 16)]
    return bytes(b)


def child_random(decoder: str, seconds: float, runs: int, hang_s: float, artifacts: Path, seed: int) -> dict:
    target = _target(decoder)
    seeds = _seeds(decoder)
    rng = random.Random(seed)
    tried = crashes = hangs = 0
    first_crash = ""
    t_end = time.monotonic() + seconds
    while (runs and tried < runs) or (not runs and time.monotonic() < t_end):
        data = _mutate(rng, seeds)
        tried += 1
        t0 = time.perf_counter()
        try:
            target(data)
        except Exception as exc:
            crashes += 1
            if not first_crash:
                first_crash = f"{type(exc).__name__}: {exc}"
                (artifacts / f"crash-{decoder}-{tried}").write_bytes(data)
        if time.perf_counter() - t0 > hang_s:
            hangs += 1
            (artifacts / f"timeout-{decoder}-{tried}").write_bytes(data)
    return {"inputs": tried, "crashes": crashes, "hangs": hangs, "first_crash": first_crash}


def child_atheris(decoder: str, seconds: float, runs: int, hang_s: float, artifacts: Path) -> None:
    import atheris

    with atheris.instrument_imports(include=["companion.drivers", "pymavlink", "cantools"]):
        target = _target(decoder)
    corpus = Path(tempfile.mkdtemp(prefix=f"corpus-{decoder}-"))
    for i, s in enumerate(_seeds(decoder)):
        (corpus / f"seed-{i}").write_bytes(s)

    def one_input(data: bytes) -> None:
        target(data)

    args = [sys.argv[0], str(corpus), f"-timeout={max(1, math.ceil(hang_s))}", "-print_final_stats=1",
            f"-artifact_prefix={artifacts}/{decoder}-", "-rss_limit_mb=3072", "-max_len=1024"]
    args.append(f"-runs={runs}" if runs else f"-max_total_time={int(seconds)}")
    atheris.Setup(args, one_input)
    atheris.Fuzz()


# ==================================================================== parent side
def _atheris_ok() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


def run_decoder(decoder: str, engine: str, seconds: float, runs: int, hang_s: float,
                artifacts: Path, seed: int) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--child", decoder, "--engine", engine, "--seconds", str(seconds),
           "--runs", str(runs), "--hang-s", str(hang_s), "--artifacts", str(artifacts), "--seed", str(seed)]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO,
                          timeout=seconds * 3 + 120 if not runs else None)
    wall = time.monotonic() - t0
    row: dict[str, Any] = {"decoder": decoder, "engine": engine, "seconds": round(wall, 1)}
    if engine == "random":
        if proc.returncode != 0:
            row.update(inputs=0, crashes=1, hangs=0, note=proc.stderr.strip().splitlines()[-1:])
        else:
            row.update(json.loads(proc.stdout.strip().splitlines()[-1]))
        return row
    out = proc.stderr
    done = re.findall(r"Done (\d+) runs in", out)
    execs = re.findall(r"stat::number_of_executed_units:\s*(\d+)", out)
    inited = re.search(r"INITED cov: (\d+)", out)
    covs = re.findall(r"cov: (\d+)", out)
    timeout = "libFuzzer: timeout" in out or "ALARM: working on the last Unit" in out
    crashed = proc.returncode != 0 and not timeout
    row.update(
        inputs=int(execs[-1]) if execs else int(done[-1]) if done else None,
        crashes=1 if crashed else 0, hangs=1 if timeout else 0,
        cov_start=int(inited.group(1)) if inited else None, cov_end=int(covs[-1]) if covs else None,
    )
    if crashed or timeout:
        tail = [ln for ln in out.splitlines() if ln.strip()][-12:]
        row["note"] = tail
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="per decoder [s]")
    ap.add_argument("--runs", type=int, default=0, help="inputs per decoder instead of --seconds")
    ap.add_argument("--engine", choices=("auto", "atheris", "random"), default="auto")
    ap.add_argument("--decoders", default=",".join(DECODERS))
    ap.add_argument("--hang-s", type=float, default=1.0, help="one input slower than this is a hang [s]")
    ap.add_argument("--artifacts", type=Path, default=None, help="folder for crash/timeout inputs")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    artifacts = args.artifacts or Path(tempfile.mkdtemp(prefix="fuzz-artifacts-"))
    artifacts.mkdir(parents=True, exist_ok=True)
    if args.child:
        if args.engine == "atheris":
            sys.argv = [sys.argv[0]]
            child_atheris(args.child, args.seconds, args.runs, args.hang_s, artifacts)
            return 0
        row = child_random(args.child, args.seconds, args.runs, args.hang_s, artifacts, args.seed)
        print(json.dumps(row))
        return 0
    engine = args.engine
    if engine == "auto":
        engine = "atheris" if _atheris_ok() else "random"
    elif engine == "atheris" and not _atheris_ok():
        print("atheris is not installed: pip install -e '.[fuzz]' (or use --engine random)", file=sys.stderr)
        return 2
    decoders = [d.strip() for d in args.decoders.split(",") if d.strip()]
    unknown = set(decoders) - set(DECODERS)
    if unknown:
        print(f"unknown decoders: {', '.join(sorted(unknown))} (choose from {', '.join(DECODERS)})",
              file=sys.stderr)
        return 2
    print(f"engine {engine}, {args.runs or args.seconds} {'inputs' if args.runs else 's'} per decoder, "
          f"hang = one input > {args.hang_s} s, {os.cpu_count()} CPUs, artifacts in {artifacts}")
    rows = []
    print(f"{'decoder':16s} {'engine':8s} {'inputs':>10s} {'crashes':>8s} {'hangs':>6s} "
          f"{'coverage':>13s} {'s':>6s}")
    for d in decoders:
        row = run_decoder(d, engine, args.seconds, args.runs, args.hang_s, artifacts, args.seed)
        rows.append(row)
        cov = f"{row.get('cov_start')}->{row.get('cov_end')}" if row.get("cov_end") is not None else "-"
        print(f"{d:16s} {engine:8s} {row.get('inputs')!s:>10s} {row['crashes']:8d} {row['hangs']:6d} "
              f"{cov:>13s} {row['seconds']:6.1f}", flush=True)
        for line in row.get("note") or []:
            print(f"    {line}")
        if row.get("first_crash"):
            print(f"    first crash: {row['first_crash']}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 1 if any(r["crashes"] or r["hangs"] for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
