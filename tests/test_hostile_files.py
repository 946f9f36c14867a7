"""Hostile files through the real command line (issue 13, items 5 and 7): refused, not obeyed.

Each file is real (in the test's tmp folder) and goes through ``python -m companion.cli`` in
a child process: a profile or mission given to ``companion --sim``, a flight log given to
``companion log export`` / ``companion plot``. Every one must give exit status 2, one error
line under 1,000 characters naming the file, no traceback, at most 300 MB peak memory
(``ru_maxrss`` of that child, from ``os.wait4``) and at most 10 s of CPU time (user + system
of that child: the machine is shared, so its wall-clock time says little; a child still
running after ``HANG_S`` is killed and fails the test as a hang).
"""

from __future__ import annotations

import json
import os
import random
import signal
import struct
import subprocess
import sys
import threading
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from companion.flightlog.recorder import Recorder

REPO = Path(__file__).resolve().parents[1]
MAX_RSS_MB = 300.0
MAX_CPU_S = 10.0
MAX_LINE = 1000
HANG_S = 120.0


@dataclass
class Outcome:
    rc: int
    stderr: str
    stdout: str
    cpu_s: float
    rss_mb: float
    killed: bool


# Linux hands a child the peak RSS of the process it was forked from (ru_maxrss survives
# fork and exec), so a test process that flew a mission earlier would be charged for it. The
# CLI is therefore started by a small launcher, and its rusage comes from the launcher's wait4.
_LAUNCHER = (
    "import json, os, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[2:], stdin=subprocess.DEVNULL)\n"
    "_, status, u = os.wait4(p.pid, 0)\n"
    "with open(sys.argv[1], 'w') as f:\n"
    "    json.dump([os.waitstatus_to_exitcode(status), u.ru_utime + u.ru_stime, u.ru_maxrss], f)\n"
)


def run_cli(args: list[str], tmp_path: Path) -> Outcome:
    """``python -m companion.cli ARGS`` in a grandchild; its own rusage from ``wait4``."""
    out, err, usage_file = tmp_path / "cli.stdout", tmp_path / "cli.stderr", tmp_path / "cli.rusage"
    with open(out, "wb") as fo, open(err, "wb") as fe:
        proc = subprocess.Popen([sys.executable, "-c", _LAUNCHER, str(usage_file), sys.executable, "-m",
                                 "companion.cli", *args], cwd=REPO, stdin=subprocess.DEVNULL,
                                stdout=fo, stderr=fe, start_new_session=True)
    killed = threading.Event()

    def kill() -> None:
        killed.set()
        os.killpg(proc.pid, signal.SIGKILL)

    timer = threading.Timer(HANG_S, kill)
    timer.start()
    try:
        proc.wait()
    finally:
        timer.cancel()
    rc, cpu_s, maxrss_kib = json.loads(usage_file.read_text()) if usage_file.exists() else (-9, HANG_S, 0)
    return Outcome(
        rc=rc,
        stderr=err.read_bytes()[:200_000].decode(errors="replace"),
        stdout=out.read_bytes()[:200_000].decode(errors="replace"),
        cpu_s=cpu_s,
        rss_mb=maxrss_kib / 1024.0,  # KiB on Linux
        killed=killed.is_set(),
    )


def assert_refused(outcome: Outcome, names: str) -> str:
    """Exit 2, one short error line naming ``names``, bounded CPU time and memory."""
    assert not outcome.killed, f"still running after {HANG_S} s (a hang)"
    lines = outcome.stderr.splitlines()
    assert outcome.rc == 2, f"rc={outcome.rc}\n{outcome.stderr[:3000]}"
    assert "Traceback" not in outcome.stderr, outcome.stderr[:3000]
    assert len(lines) == 1, outcome.stderr[:3000]
    line = lines[0]
    assert line.startswith("companion: error: ") and len(line) < MAX_LINE, line[:3000]
    assert names in line, line
    assert outcome.cpu_s <= MAX_CPU_S, f"{outcome.cpu_s:.1f} s of CPU"
    assert outcome.rss_mb <= MAX_RSS_MB, f"peak {outcome.rss_mb:.0f} MB"
    print(f"refused: exit {outcome.rc}, {outcome.cpu_s:.2f} s CPU, peak {outcome.rss_mb:.0f} MB, "
          f"{len(line)} chars: {line[:160]}")  # the figures of the report (pytest -s)
    return line


# ---------------------------------------------------------------- profiles and missions
def alias_bomb(path: Path, levels: int = 9) -> Path:
    """Billion laughs: 9 levels of 9 aliases each, 9^9 = 387 million nodes once expanded."""
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    prev = "a"
    for name in "bcdefghijklmnop"[: levels - 1]:
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
        prev = name
    path.write_text("\n".join(lines) + "\n")
    return path


def include_chain(folder: Path, depth: int, fan_out: int) -> Path:
    """``f0.yaml`` includes ``f1.yaml`` ``fan_out`` times, and so on ``depth`` levels down."""
    folder.mkdir()
    for i in range(depth):
        names = ", ".join([f"f{i + 1}.yaml"] * fan_out)
        (folder / f"f{i}.yaml").write_text(f"include: [{names}]\nkey{i}: 1\n")
    (folder / f"f{depth}.yaml").write_text("app: {mission: paper}\n")
    return folder / "f0.yaml"


def test_alias_bomb_profile(tmp_path: Path) -> None:
    bomb = alias_bomb(tmp_path / "bomb.yaml")
    assert bomb.stat().st_size < 600
    line = assert_refused(run_cli(["--sim", "--profile", str(bomb)], tmp_path), "bomb.yaml")
    assert "alias" in line


@pytest.mark.slow
def test_alias_bomb_mission_and_set_value(tmp_path: Path) -> None:
    bomb = alias_bomb(tmp_path / "bomb-mission.yaml")
    assert_refused(run_cli(["--sim", "--mission", str(bomb)], tmp_path), "bomb-mission.yaml")
    value = "{" + bomb.read_text().replace("\n", ", ").rstrip(", ") + "}"
    assert_refused(run_cli(["--sim", "--set", f"app.mission={value}"], tmp_path), "--set app.mission")


def test_100_mb_profile(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.write(b"app:\n  mission: paper\n  log_dir: '")
        block = b"x" * (1 << 20)
        for _ in range(100):
            f.write(block)
        f.write(b"'\n")
    try:
        line = assert_refused(run_cli(["--sim", "--profile", str(big)], tmp_path), "big.yaml")
        assert "bytes" in line
    finally:
        big.unlink()


def test_binary_garbage_profile(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.yaml"
    garbage.write_bytes(random.Random(13).randbytes(64 * 1024))
    assert_refused(run_cli(["--sim", "--profile", str(garbage)], tmp_path), "garbage.yaml")


@pytest.mark.slow
def test_nul_bytes_profile(tmp_path: Path) -> None:
    nul = tmp_path / "nul.yaml"
    nul.write_bytes(b"app:\n  mission: paper\n" + b"\x00" * 4096)
    assert_refused(run_cli(["--sim", "--profile", str(nul)], tmp_path), "nul.yaml")


def test_dev_zero_profile_and_mission(tmp_path: Path) -> None:
    assert_refused(run_cli(["--sim", "--profile", "/dev/zero"], tmp_path), "/dev/zero")
    link = tmp_path / "zero.yaml"
    link.symlink_to("/dev/zero")
    assert_refused(run_cli(["--sim", "--mission", str(link)], tmp_path), "/dev/zero")  # the link resolved


def test_fifo_profile_and_mission_do_not_block(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    line = assert_refused(run_cli(["--sim", "--profile", str(fifo)], tmp_path), "fifo.yaml")
    assert "FIFO" in line
    assert_refused(run_cli(["--sim", "--mission", str(fifo)], tmp_path), "fifo.yaml")


def test_include_chain_1000_deep(tmp_path: Path) -> None:
    top = include_chain(tmp_path / "chain", 1000, 1)
    line = assert_refused(run_cli(["--sim", "--profile", str(top)], tmp_path), "f0.yaml")
    assert "levels of includes" in line


def test_include_doubling_per_level(tmp_path: Path) -> None:
    top = include_chain(tmp_path / "double", 15, 2)  # 2^15 reads without a count bound
    line = assert_refused(run_cli(["--sim", "--profile", str(top)], tmp_path), "f0.yaml")
    assert "files read" in line


# ---------------------------------------------------------------- flight logs (MCAP)
MAGIC = b"\x89MCAP0\r\n"


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _str(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _head() -> bytes:
    """Magic, header, one JSON-schema schema and one JSON channel ``/x`` (id 1)."""
    schema = b'{"type":"object","properties":{"t_s":{"type":"number"},"v":{"type":"number"}}}'
    return (MAGIC + _record(0x01, _str("") + _str("hostile"))
            + _record(0x03, struct.pack("<H", 1) + _str("x") + _str("jsonschema")
                      + struct.pack("<I", len(schema)) + schema)
            + _record(0x04, struct.pack("<HH", 1, 1) + _str("/x") + _str("json") + struct.pack("<I", 0)))


def _messages(n: int) -> bytes:
    return b"".join(_record(0x05, struct.pack("<HIQQ", 1, i, i, i) + b'{"t_s":%d,"v":%d}' % (i, i))
                    for i in range(n))


def _chunk(size: int, crc: int, compression: str, data: bytes, data_len: int | None = None) -> bytes:
    body = (struct.pack("<QQQI", 0, 0, size, crc) + _str(compression)
            + struct.pack("<Q", len(data) if data_len is None else data_len) + data)
    return _record(0x06, body)


def _footer() -> bytes:
    return _record(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def zstd_zeros(total: int, content_size: int | None) -> bytes:
    """A zstd frame of ``total`` zero bytes built of RLE blocks (4 bytes per 128 KiB):
    2 GiB in 64 KiB. ``content_size``: the size the frame header claims (None: none)."""
    if content_size is None:
        frame = struct.pack("<I", 0xFD2FB528) + bytes([0x00, 7 << 3])  # window 128 KiB
    else:
        frame = struct.pack("<I", 0xFD2FB528) + bytes([0xC0, 7 << 3]) + struct.pack("<Q", content_size)
    block = 1 << 17
    sizes = [block] * (total // block) + ([total % block] if total % block else [])
    parts = [frame]
    for k, size in enumerate(sizes):
        last = 1 if k == len(sizes) - 1 else 0
        parts.append((last | (1 << 1) | (size << 3)).to_bytes(3, "little") + b"\x00")
    return b"".join(parts)


def test_zstd_zeros_helper_is_a_real_zstd_frame() -> None:
    zstandard = pytest.importorskip("zstandard")
    stream = zstandard.ZstdDecompressor().decompressobj()
    assert stream.decompress(zstd_zeros(300_001, None)) == bytes(300_001)
    assert zstandard.decompress(zstd_zeros(5000, 5000)) == bytes(5000)


def good_log(path: Path, n: int = 300) -> Path:
    """A real recorder log: ``/x`` with ``i`` = 0..n-1, a chunk every 50 records."""
    now = [0.0]
    rec = Recorder(path, flush_interval_s=1.0, clock=lambda: now[0])
    ch = rec.channel("/x", ["i"])
    for i in range(n):
        ch.append(i * 0.01, i)
        if i % 50 == 49:
            now[0] += 1.0
            rec.drain()
    rec.close()
    return path


_PAST = _messages(1) + struct.pack("<BQ", 0x05, 1 << 40) + b"xx"  # the 2nd record runs on for 1 TiB

LOGS = {
    # 2 GiB of zeros in 64 KiB, the chunk saying so
    "zstd-bomb.mcap": lambda: _head() + _chunk(2 << 30, 0, "zstd", zstd_zeros(2 << 30, 2 << 30)) + _footer(),
    # the same bomb under a chunk header that claims 1000 bytes
    "zstd-bomb-lying.mcap": lambda: _head() + _chunk(1000, 0, "zstd", zstd_zeros(2 << 30, None)) + _footer(),
    # 64 MiB of zeros, at the chunk bound: decompressed, then refused (opcode 0)
    "zstd-zeros-64mib.mcap": lambda: _head() + _chunk(64 << 20, 0, "zstd", zstd_zeros(64 << 20, 64 << 20))
    + _footer(),
    # a chunk whose records claim 2^40 bytes
    "chunk-2e40.mcap": lambda: _head() + _chunk(100, zlib.crc32(_messages(3)), "", _messages(3), 1 << 40)
    + _footer(),
    # a first record whose length is 2^40 (the file holds 200 bytes of it)
    "record-2e40.mcap": lambda: _head() + struct.pack("<BQ", 0x06, 1 << 40) + bytes(200),
    # a message record inside a chunk running past the chunk's end
    "message-past-chunk.mcap": lambda: _head() + _chunk(
        len(_PAST), zlib.crc32(_PAST), "", _PAST) + _footer(),
    "unknown-compression.mcap": lambda: _head() + _chunk(10, 0, "bz9" * 100, bytes(10)) + _footer(),
    "not-mcap.mcap": lambda: b"PK\x03\x04 this is a zip file, not a flight log\n" * 50,
    "garbage.mcap": lambda: random.Random(7).randbytes(64 * 1024),
}


DEFAULT_LOGS = ["zstd-bomb.mcap", "record-2e40.mcap"]


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=() if n in DEFAULT_LOGS else pytest.mark.slow) for n in sorted(LOGS)])
def test_hostile_log_export(name: str, tmp_path: Path) -> None:
    log = tmp_path / name
    log.write_bytes(LOGS[name]())
    out = tmp_path / "csv"
    assert_refused(run_cli(["log", "export", str(log), "--csv", "--out", str(out)], tmp_path), name)
    assert not out.exists()  # nothing written for a log that was refused


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=() if n == "zstd-bomb-lying.mcap" else pytest.mark.slow) for n in sorted(LOGS)])
def test_hostile_log_plot(name: str, tmp_path: Path) -> None:
    log = tmp_path / name
    log.write_bytes(LOGS[name]())
    assert_refused(run_cli(["plot", str(log), "--out", str(tmp_path / "fig")], tmp_path), name)


def test_dev_zero_and_fifo_log(tmp_path: Path) -> None:
    assert_refused(run_cli(["log", "export", "/dev/zero", "--csv", "--out", str(tmp_path / "c")], tmp_path),
                   "/dev/zero")
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    assert_refused(run_cli(["plot", str(fifo), "--out", str(tmp_path / "f")], tmp_path), "fifo.mcap")


def test_truncated_log_before_any_record(tmp_path: Path) -> None:
    data = good_log(tmp_path / "full.mcap").read_bytes()
    for size in (40,):
        cut = tmp_path / f"cut{size}.mcap"
        cut.write_bytes(data[:size])
        assert_refused(run_cli(["log", "export", str(cut), "--csv", "--out", str(tmp_path / f"c{size}")],
                               tmp_path), f"cut{size}.mcap")


def test_truncated_log_mid_flight_is_read_up_to_the_tail(tmp_path: Path) -> None:
    """A log cut in its middle (a killed writer) is what the reader is built to recover:
    the records before the cut are exported, exit 0, with one warning line."""
    data = good_log(tmp_path / "full.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "csv"
    outcome = run_cli(["log", "export", str(cut), "--csv", "--out", str(out)], tmp_path)
    assert outcome.rc == 0, outcome.stderr
    lines = outcome.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("companion: warning: ") and "truncated tail" in lines[0]
    assert len(lines[0]) < MAX_LINE
    values = np.loadtxt(out / "x.csv", delimiter=",", skiprows=1, usecols=1, ndmin=1)
    assert 0 < len(values) < 300 and list(values) == list(range(len(values)))  # a prefix, in order
    assert outcome.cpu_s <= MAX_CPU_S and outcome.rss_mb <= MAX_RSS_MB


def test_good_log_still_exports(tmp_path: Path) -> None:
    log = good_log(tmp_path / "good.mcap")
    outcome = run_cli(["log", "export", str(log), "--csv", "--out", str(tmp_path / "csv")], tmp_path)
    assert outcome.rc == 0 and outcome.stderr == "", outcome.stderr
    values = np.loadtxt(tmp_path / "csv" / "x.csv", delimiter=",", skiprows=1, usecols=1)
    assert list(values) == list(range(300))
