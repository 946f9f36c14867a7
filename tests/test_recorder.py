"""Flight log recorder: MCAP round trip, viewer compatibility, crash durability, write faults."""

from __future__ import annotations

import csv
import errno
import json
import logging
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.flightlog.recorder import EVENTS_TOPIC, Recorder, read_log
from companion.flightlog.tools import export_csv, plot_log


class FakeClock:
    """Manual monotonic clock [s] pacing the recorder's flush interval."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _enospc(_data: object) -> int:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_round_trip_values_types_and_events(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    clock = FakeClock()
    rec = Recorder(path, flush_interval_s=1.0, clock=clock)
    joints = rec.channel("/arm/joints", ["t_s", "q1", "q2", "q3"])
    status = rec.channel("/status", {"mode": str, "armed": bool, "count": int})
    rng = np.random.default_rng(1)
    q = rng.normal(size=(300, 3))
    for i in range(300):
        joints.append(i * 1e-3, *q[i])  # numpy float64 values, as the loops produce them
        if i % 100 == 0:
            status.append(i * 1e-3, f"mode{i}", i % 200 == 0, i)
            rec.drain()
        if i == 150:
            clock.now = 1.5  # one commit in the middle
    joints.append(0.3, float("nan"), float("inf"), 1.0)
    rec.event(0.05, "phase", "contact", force_n=2.5)
    rec.event(0.20, "fault", "arm: stale joint sample")
    rec.close()
    rec.close()  # idempotent

    log = read_log(path)
    assert set(log) == {"/arm/joints", "/status", EVENTS_TOPIC}
    j = log["/arm/joints"]
    assert list(j) == ["t_s", "q1", "q2", "q3"]
    np.testing.assert_array_equal(j["t_s"][:300], np.arange(300) * 1e-3)
    np.testing.assert_array_equal(np.column_stack([j["q1"], j["q2"], j["q3"]])[:300], q)  # exact
    assert math.isnan(j["q1"][300]) and math.isnan(j["q2"][300]) and j["q3"][300] == 1.0  # NaN/inf -> null
    s = log["/status"]
    assert list(s["mode"]) == ["mode0", "mode100", "mode200"]
    assert s["armed"].dtype == bool and list(s["armed"]) == [True, False, True]
    assert list(s["count"]) == [0, 100, 200]
    ev = log[EVENTS_TOPIC]
    assert list(ev["kind"]) == ["phase", "fault"]
    assert list(ev["text"]) == ["contact", "arm: stale joint sample"]
    assert ev["force_n"][0] == 2.5 and math.isnan(ev["force_n"][1])
    h = rec.health()
    assert h.records_written == 301 + 3 + 2 and h.records_dropped == 0 and h.write_errors == 0
    assert h.bytes_written == path.stat().st_size


def test_file_is_indexed_mcap_with_json_schema_channels(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    before_ns = time.time_ns()
    with Recorder(path) as rec:
        pos = rec.channel("/platform/position", ["x", "y", "z"])
        flag = rec.channel("/flags", {"ok": bool, "name": str, "n": int})
        for i in range(50):
            pos.append(1.0 + i * 0.01, i, 2.0 * i, -1.0)
        flag.append(1.0, True, "a", 3)
        rec.event(1.2, "phase", "hover")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 52
        assert summary.chunk_indexes, "a closed file must be indexed"
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {"/platform/position", "/flags", EVENTS_TOPIC}
        for chan in channels.values():
            assert chan.message_encoding == "json"
            schema = summary.schemas[chan.schema_id]
            assert schema.encoding == "jsonschema"
        props = json.loads(summary.schemas[channels["/flags"].schema_id].data)["properties"]
        assert {k: v["type"] for k, v in props.items()} == {
            "t_s": "number", "ok": "boolean", "name": "string", "n": "number"
        }
        props = json.loads(summary.schemas[channels["/platform/position"].schema_id].data)["properties"]
        assert list(props) == ["t_s", "x", "y", "z"]
        msgs = [(c.topic, m, json.loads(m.data)) for _, c, m in reader.iter_messages()]
    first = next(d for t, _, d in msgs if t == "/platform/position")
    assert first == {"t_s": 1.0, "x": 0, "y": 0.0, "z": -1.0}
    m = next(m for t, m, _ in msgs if t == "/platform/position")
    # log times in real UTC (the date of the flight in a viewer); the mission time in t_s
    assert m.log_time == m.publish_time
    assert before_ns + 1_000_000_000 <= m.log_time <= time.time_ns() + 1_000_000_000


def test_log_times_are_epoch_plus_mission_time(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    epoch = 1_765_000_000_000_000_000  # 2025-12-06 in ns since 1970
    with Recorder(path, epoch_ns=epoch) as rec:
        rec.channel("/x", ["v"]).append(2.5, 1.0)
    with open(path, "rb") as f:
        m = next(m for _, c, m in make_reader(f).iter_messages() if c.topic == "/x")
    assert m.log_time == m.publish_time == epoch + 2_500_000_000
    assert json.loads(m.data)["t_s"] == 2.5


def test_commit_makes_data_readable_before_close(tmp_path: Path) -> None:
    """After a flush interval the data are in the (still open, footer-less) file."""
    path = tmp_path / "open.mcap"
    clock = FakeClock()
    rec = Recorder(path, flush_interval_s=0.5, clock=clock)
    ch = rec.channel("/x", ["v"])
    for i in range(10):
        ch.append(i * 0.1, float(i))
    rec.drain()  # no commit yet: chunk still open
    assert "/x" not in read_log(path)
    clock.now = 0.6
    rec.drain()
    assert list(read_log(path)["/x"]["v"]) == list(map(float, range(10)))
    assert rec.health().records_written == 10
    rec.close()


_KILL_CHILD = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from companion.flightlog.recorder import Recorder
    rec = Recorder(Path(sys.argv[1]), flush_interval_s=float(sys.argv[2]))
    ch = rec.channel("/loop", ["i", "x"])
    print("ready", flush=True)
    i = 0
    next_drain = time.monotonic()
    while True:
        t = time.monotonic()
        ch.append(t, i, 0.5 * i)
        i += 1
        if t >= next_drain:
            rec.drain()
            next_drain = t + 0.02
        time.sleep(0.001)
    """
)


def test_kill_9_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = tmp_path / "child.py"
    script.write_text(_KILL_CHILD)
    flush_s = 0.2
    proc = subprocess.Popen(
        [sys.executable, str(script), str(path), str(flush_s)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        t_start = time.monotonic()
        time.sleep(1.4 + random.uniform(0.0, flush_s))  # ~1.5 s, at a random phase of the flush period
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - any error: no footer
        make_reader(f).get_summary()
    data = read_log(path)["/loop"]
    t = data["t_s"]
    lost_s = t_kill - t[-1]
    print(f"kill -9: {len(t)} records, last {lost_s * 1e3:.0f} ms before the kill")
    assert lost_s <= 1.0 + flush_s  # the requirement
    assert lost_s <= 2 * flush_s + 0.15  # this design: one open chunk + one drain (+ scheduling slack)
    assert t[0] - t_start < 0.1
    np.testing.assert_array_equal(data["i"], np.arange(len(t)))  # nothing missing before the tail
    np.testing.assert_array_equal(data["x"], 0.5 * np.arange(len(t)))


def test_write_failure_is_counted_and_recovers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "full.mcap"
    clock = FakeClock()
    rec = Recorder(path, flush_interval_s=1.0, clock=clock)
    ch = rec.channel("/x", ["v"])
    real_write = rec._file.write
    monkeypatch.setattr(rec._file, "write", _enospc)
    caplog.set_level(logging.WARNING, logger="companion.flightlog.recorder")
    t = 0.0
    for _interval in range(5):  # five failing flush intervals: no exception reaches the loop
        for _ in range(20):
            ch.append(t, t * 2.0)
            t += 0.01
        clock.now += 1.0
        rec.drain()
    h = rec.health()
    assert h.write_errors == 5 and h.records_written == 0 and h.records_dropped == 0
    assert h.last_error is not None and "No space left" in h.last_error
    assert h.failing and h.fault_episodes == 1
    # 20 in the staged chunk that failed, 80 queued as records, 1 warning event on /events
    assert h.records_buffered == 101
    warnings = [r.getMessage() for r in caplog.records if "No space left" in r.getMessage()]
    assert len(warnings) == 1  # once per episode, not once per failed drain
    monkeypatch.setattr(rec._file, "write", real_write)
    clock.now += 1.0
    rec.drain()
    h = rec.health()
    assert h.records_written == 101 and h.write_errors == 5 and not h.failing
    assert h.records_buffered == 1  # the "works again" event, written with the next drain
    assert any("works again" in r.getMessage() for r in caplog.records)
    rec.close()
    log = read_log(path)
    v = log["/x"]
    np.testing.assert_allclose(v["t_s"], np.arange(100) * 0.01)
    np.testing.assert_allclose(v["v"], np.arange(100) * 0.02)
    texts = list(log[EVENTS_TOPIC]["text"])
    assert len(texts) == 2 and "No space left" in texts[0] and "works again" in texts[1]
    assert rec.summary() == {
        "log_write_errors": 5, "log_fault_episodes": 1, "records_dropped": 0, "records_written": 102,
        "log_failing": False, "log_last_error": h.last_error,
    }
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None  # complete file after recovery


def test_short_and_interrupted_writes_resume_at_the_right_byte(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A write that stores only part of the data and then fails must not corrupt the file."""
    path = tmp_path / "short.mcap"
    clock = FakeClock()
    rec = Recorder(path, flush_interval_s=1.0, clock=clock)
    ch = rec.channel("/x", ["v"])
    real_write = rec._file.write
    calls = {"n": 0}

    def flaky(data: memoryview) -> int:
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            raise OSError(errno.EIO, "I/O error")
        return real_write(data[:37])  # short write

    monkeypatch.setattr(rec._file, "write", flaky)
    for i in range(200):
        ch.append(i * 0.01, float(i))
        if i % 10 == 9:
            clock.now += 0.5
            rec.drain()
    for _ in range(10_000):  # let the retries finish
        if not rec._unwritten:
            break
        rec.drain()
    monkeypatch.setattr(rec._file, "write", real_write)
    rec.close()
    assert rec.health().write_errors > 0
    np.testing.assert_array_equal(read_log(path)["/x"]["v"], np.arange(200.0))
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None


def test_bounded_buffer_drops_oldest_and_counts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "bounded.mcap"
    clock = FakeClock()
    rec = Recorder(path, flush_interval_s=1.0, clock=clock, max_buffered_records=100)
    ch = rec.channel("/x", ["i"])
    real_write = rec._file.write
    monkeypatch.setattr(rec._file, "write", _enospc)
    for i in range(10):
        ch.append(float(i), i)
    clock.now = 1.0
    rec.drain()  # records 0..9 are in the chunk that failed to write
    for i in range(10, 260):
        ch.append(float(i), i)
        if i % 25 == 0:
            rec.drain()
    rec.drain()
    h = rec.health()
    assert h.records_dropped == 150
    assert h.records_buffered == 111  # 10 in the failed chunk, 100 queued, the warning event
    monkeypatch.setattr(rec._file, "write", real_write)
    rec.close()
    assert list(read_log(path)["/x"]["i"]) == [*range(10), *range(160, 260)]


def test_append_is_cheap_and_does_no_io(tmp_path: Path) -> None:
    path = tmp_path / "hot.mcap"
    rec = Recorder(path)
    ch = rec.channel("/arm/joints", ["q1", "q2", "q3", "q4", "q5", "q6"])
    size = path.stat().st_size
    n = 20_000
    for i in range(n):
        ch.append(i * 1e-3, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    # nothing written by the hot path (its speed is a bench/ measurement, not asserted here)
    assert path.stat().st_size == size
    rec.close()
    assert len(read_log(path)["/arm/joints"]["q6"]) == n


def test_appends_racing_with_drain_are_not_lost(tmp_path: Path) -> None:
    path = tmp_path / "race.mcap"
    rec = Recorder(path, flush_interval_s=0.05, max_buffered_records=1_000_000)
    ch = rec.channel("/x", ["i"])
    n = 30_000
    done = threading.Event()

    def producer() -> None:
        for i in range(n):
            ch.append(i * 1e-3, i)
        done.set()

    th = threading.Thread(target=producer)
    th.start()
    while not done.is_set():
        rec.drain()
    th.join()
    rec.close()
    np.testing.assert_array_equal(read_log(path)["/x"]["i"], np.arange(n))


def test_channel_declaration_rules(tmp_path: Path) -> None:
    with Recorder(tmp_path / "c.mcap") as rec:
        a = rec.channel("/a", ["t_s", "x"])
        assert rec.channel("/a", ["x"]) is a  # t_s is implicit
        with pytest.raises(ValueError):
            rec.channel("/a", ["y"])
        with pytest.raises(ValueError):
            rec.channel("/b", ["x", "x"])
        a.append(0.0, 1.0, 2.0)  # wrong arity: dropped at drain, counted, never raised
        a.append(0.1, 3.0)
    assert rec.health().records_dropped == 1
    a.append(1.0, 1.0)  # after close: ignored, bounded
    assert list(read_log(tmp_path / "c.mcap")["/a"]["x"]) == [3.0]


def _sample_log(path: Path) -> None:
    with Recorder(path) as rec:
        pos = rec.channel("/platform/position", ["x", "y", "z", "x_sp", "y_sp", "z_sp"])
        force = rec.channel("/arm/force", ["fx", "fx_des"])
        joints = rec.channel("/arm/joints", [f"q{i}" for i in range(1, 9)])
        status = rec.channel("/status", {"mode": str})
        for i in range(200):
            t = i * 0.01
            pos.append(t, math.sin(t), math.cos(t), 1.0, 0.0, 1.0, 1.0)
            force.append(t, 2.0 + 0.1 * math.sin(5 * t), 2.0)
            joints.append(t, *[0.1 * k * t for k in range(8)])
            status.append(t, "hover")
        rec.event(1.0, "phase", "contact")


def test_export_csv_one_file_per_topic(tmp_path: Path) -> None:
    log = tmp_path / "f.mcap"
    _sample_log(log)
    paths = export_csv(log, tmp_path / "csv")
    names = {p.name for p in paths}
    assert names == {"platform_position.csv", "arm_force.csv", "arm_joints.csv", "status.csv", "events.csv"}
    with open(tmp_path / "csv" / "arm_force.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s", "fx", "fx_des"] and len(rows) == 201
    assert float(rows[11][0]) == 0.1 and float(rows[11][2]) == 2.0
    assert float(rows[11][1]) == 2.0 + 0.1 * math.sin(0.5)
    with open(tmp_path / "csv" / "status.csv", newline="") as f:
        assert next(csv.reader(f)) == ["t_s", "mode"]


def test_plot_log_writes_figures(tmp_path: Path) -> None:
    log = tmp_path / "f.mcap"
    _sample_log(log)
    paths = plot_log(log, tmp_path / "fig")
    names = {p.name for p in paths}
    # joints has 8 fields -> two figures; position groups x with x_sp; /status has no numbers
    expected = {"platform_position.png", "arm_force.png", "arm_joints.png", "arm_joints_2.png", "force.png"}
    assert names == expected
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5_000


def test_read_log_survives_truncation_at_any_byte(tmp_path: Path) -> None:
    """Whatever byte the writer died at, read_log returns a prefix of the records, never raises."""
    full = tmp_path / "full.mcap"
    clock = FakeClock()
    rec = Recorder(full, flush_interval_s=1.0, clock=clock)
    ch = rec.channel("/x", ["i"])
    for i in range(60):
        ch.append(i * 0.1, i)
        if i % 10 == 9:
            clock.now += 1.0  # one chunk per 10 records
            rec.drain()
    rec.close()
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    counts = []
    for size in range(0, len(data) + 1, 7):
        cut.write_bytes(data[:size])
        got = read_log(cut).get("/x", {}).get("i", np.array([], dtype=np.int64))
        np.testing.assert_array_equal(got, np.arange(len(got)))  # a prefix, in order
        counts.append(len(got))
    assert counts == sorted(counts) and counts[-1] >= 50 and set(counts) >= {0, 10, 20, 30, 40, 50}


def test_plain_number_records_have_the_bytes_json_gives(tmp_path: Path) -> None:
    """Records of plain floats and ints take the recorder's formatted path; each message
    must be the compact ``json.dumps`` text of the record, whichever path wrote it."""
    path = tmp_path / "flight.mcap"
    rows = [
        (0.001, 0.1, -0.0, 3),
        (0.002, 1e16, 2.5e-300, -7),
        (0.003, 1 / 3, 12345678901234567890, 0.0),
        (0.004, float("nan"), 1.0, 2),  # NaN: null
        (0.005, np.float64(0.7), True, None),  # numpy, bool, None: the general path
        (0.006, 1e308, 1e308, 10**400),  # a sum that overflows, an int beyond float
    ]
    with Recorder(path) as rec:
        chan = rec.channel("/n", ["a", 'b"%', "c"])
        for row in rows:
            chan.append(*row)
    with open(path, "rb") as f:
        data = [m.data for _, c, m in make_reader(f).iter_messages() if c.topic == "/n"]
    assert len(data) == len(rows)
    for raw, row in zip(data, rows, strict=True):
        plain = [None if isinstance(v, float) and math.isnan(v) else v for v in row]
        record = dict(zip(["t_s", "a", 'b"%', "c"], plain, strict=True))
        assert raw == json.dumps(record, separators=(",", ":"), default=float).encode()
