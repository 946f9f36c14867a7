"""Flight log recorder: flat records from the fixed-rate loops into an MCAP file.

Every topic is a JSON-schema channel (schema encoding ``jsonschema``, message encoding ``json``)
whose messages are flat records ``{"t_s": ..., "q1": ..., ...}``, so the log opens in Foxglove
and PlotJuggler without any custom schema, and ``companion.flightlog.tools`` turns it into CSV and
figures.

Threads and cost
----------------
* :meth:`Channel.append` is the hot path of the 1 kHz loops: it appends one tuple to a Python
  list (atomic under the GIL) and does nothing else -- no JSON, no I/O, no lock, no check.
* :meth:`Recorder.drain` runs in the slower log loop (about 50 Hz). It takes what is buffered
  (``len`` + slice + ``del`` slice, so appends racing with it are kept for the next drain),
  JSON-encodes it and hands it to the MCAP writer.

Durability design
-----------------
The MCAP writer never touches the disk: it writes into an in-memory staging stream, and the
recorder copies the staged bytes into the file with its own raw (unbuffered) ``write`` calls.
Messages go into zstd- (if ``zstandard`` is installed, else un-) compressed chunks, and every
``flush_interval_s`` (by ``clock``) the recorder closes the open chunk (``Writer.flush``), writes
it and its message indexes to the file and calls ``os.fsync``. So

* a killed process (``kill -9``) loses the open chunk plus what the hot buffers held since the
  last drain: at most ``flush_interval_s`` + one drain period of data. The data before it are
  in the kernel, so the file can be read up to the truncated tail by :func:`read_log`;
* a power loss loses at most the same, since the closed chunks were fsynced;
* a cleanly closed file is complete and indexed (chunk + message indexes, statistics, summary).

Chunks were chosen over an unchunked data section because they give an indexed file (Foxglove
and PlotJuggler seek in long flights) and compression; the price is that data reach the disk
once per ``flush_interval_s`` rather than once per drain. With an mcap library lacking
``Writer.flush`` (older than the installed one) the recorder falls back to unchunked writing,
where every drain reaches the file.

Faults (a full disk, an I/O error)
----------------------------------
No ``OSError`` from writing or fsyncing ever reaches the caller (``ENOSPC``, ``EIO``,
``EFBIG``...), so the loops that append and drain fly on. The recorder counts every failed
attempt, warns **once** per failure episode through :mod:`logging` (and again once when
writing works again), records both as ``warning`` events on ``/events`` (written once
there is room, so the log shows where its gap is), keeps the bytes already staged (at most
one chunk) and stops encoding; records keep arriving and wait in a bounded per-channel
queue (``max_buffered_records``, oldest dropped first, counted). Every following drain
retries; when the write succeeds, the queued records are encoded and written. Bytes
written before a failure are never rewritten, so a file that filled the disk stays a valid
(possibly footer-less) MCAP that :func:`read_log` reads up to its last complete chunk.
Records still unwritten when :meth:`Recorder.close` gives up are counted as dropped.
:meth:`Recorder.health` has the counters, :meth:`Recorder.summary` the flat figures for
``summary.json`` (``log_write_errors``, ``records_dropped``, ...).
"""

from __future__ import annotations

import functools
import io
import json
import logging
import math
import os
import stat
import struct
import time
import zlib
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel as McapChannel
from mcap.records import Schema as McapSchema
from mcap.writer import CompressionType, Writer

__all__ = ["EVENTS_TOPIC", "Channel", "LogReadError", "Recorder", "RecorderHealth", "read_log"]

_log = logging.getLogger(__name__)

EVENTS_TOPIC = "/events"
"""Built-in topic of :meth:`Recorder.event` records (fields ``t_s, kind, text`` + extras)."""

_TIME_FIELD = "t_s"
_JSON_TYPES: dict[type, str] = {bool: "boolean", int: "number", float: "number", str: "string"}
_WARN_PERIOD_S = 5.0

try:  # zstandard is optional for the mcap package; compress chunks when it is there
    import zstandard as _zstandard  # noqa: F401

    _COMPRESSION = CompressionType.ZSTD
except ImportError:  # pragma: no cover - depends on the environment
    _COMPRESSION = CompressionType.NONE

_CHUNK_CLOSE_AVAILABLE = hasattr(Writer, "flush")


def _json_type(value: object) -> str:
    """JSON-schema type name of one field value (bool before int: bool is an int)."""
    for py_type, name in _JSON_TYPES.items():
        if isinstance(value, py_type):
            return name
    if isinstance(value, np.bool_):
        return "boolean"
    if isinstance(value, np.number):
        return "number"
    return "string"


def _json_default(obj: object) -> object:
    """``json.dumps`` fallback: numpy scalars and arrays as Python values, the rest as text."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _finite(value: object) -> object:
    """Non-finite floats as ``None`` (JSON ``null``): ``NaN`` is not JSON and breaks viewers."""
    if isinstance(value, float | np.floating) and not math.isfinite(float(value)):
        return None
    return value


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)


def _encode(record: dict[str, object]) -> bytes:
    """One record as compact JSON; NaN/inf become ``null`` (read back as NaN)."""
    try:
        text = _ENCODER.encode(record)
    except ValueError:
        text = _ENCODER.encode({k: _finite(v) for k, v in record.items()})
    return text.encode()


_NUMBER_TYPES = frozenset((float, int))


@functools.lru_cache(maxsize=64)  # per channel, asked again on every drain
def _record_format(names: tuple[str, ...]) -> str:
    """``%``-format of a record of plain numbers with these field names, giving the text
    :func:`_encode` gives (keys as the encoder writes them, each value by ``%r``)."""
    keys = (_ENCODER.encode(name).replace("%", "%%") for name in names)
    return "{" + ",".join(f"{key}:%r" for key in keys) + "}"


def _first_record_length(data: bytes) -> int:
    """Bytes of the MCAP Chunk record (opcode 0x06, uint64 length) that ``data`` starts
    with; all of ``data`` if it starts with anything else."""
    if len(data) >= 9 and data[0] == 0x06:
        return min(len(data), 9 + int.from_bytes(data[1:9], "little"))
    return len(data)


def _ns(t_s: float, epoch_ns: int = 0) -> int:
    """MCAP timestamp (uint64 ns): ``epoch_ns`` + ``t_s`` [s]; negative or non-finite times
    give ``epoch_ns`` (the start of the log)."""
    if not math.isfinite(t_s) or t_s <= 0.0:
        return epoch_ns
    return epoch_ns + round(t_s * 1e9)


class _StagingStream:
    """In-memory write target of the MCAP writer; ``tell`` is the offset in the real file."""

    def __init__(self) -> None:
        self._base = 0
        self._buf = bytearray()

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._base + len(self._buf)

    def flush(self) -> None:
        """Nothing to do: the recorder moves the bytes to the file itself."""

    def take(self) -> bytes:
        """Everything staged since the last call, removed from the stage."""
        data = bytes(self._buf)
        self._base += len(data)
        self._buf.clear()
        return data


@dataclass(frozen=True)
class RecorderHealth:
    """Counters of a :class:`Recorder`, for the status display and the safety log."""

    records_written: int
    """Records in chunks that reached the file (kernel), at every fsync interval and at close."""
    records_buffered: int
    """Records waiting in memory (hot buffers, retry queues and the open chunk)."""
    records_dropped: int
    """Records discarded: oldest-first when a retry queue was full, or malformed appends."""
    write_errors: int
    """``OSError`` count from write/fsync/close (each failed attempt counts once)."""
    last_error: str | None
    """Text of the most recent ``OSError``, ``None`` if there never was one."""
    bytes_written: int
    """Bytes of MCAP data that reached the file."""
    failing: bool = False
    """The last write attempt failed (disk full, I/O error): records are being held back."""
    fault_episodes: int = 0
    """How many times writing started failing after it had worked (each warned once)."""


class Channel:
    """One topic of flat records; created by :meth:`Recorder.channel`.

    :param topic: MCAP topic, e.g. ``"/arm/joints"``.
    :param fields: value field names after ``t_s`` (``t_s`` is always the first field).
    :param types: JSON-schema type per field, or ``None`` to infer from the first record.
    """

    __slots__ = ("_buf", "_channel_id", "_pending", "_seq", "fields", "topic", "types")

    def __init__(self, topic: str, fields: tuple[str, ...], types: dict[str, str] | None) -> None:
        self.topic = topic
        self.fields = fields
        self.types = types
        self._buf: list[tuple[Any, ...]] = []
        self._pending: deque[tuple[Any, ...]] = deque()
        self._channel_id: int | None = None
        self._seq = 0

    def append(self, t_s: float, *values: Any) -> None:
        """Buffer one record: ``t_s`` [s] then one value per field, in declared order.

        The hot path: one tuple appended to a list, nothing else. The arity is checked later by
        :meth:`Recorder.drain` (malformed records are dropped and counted).
        """
        self._buf.append((t_s, values))


class Recorder:
    """Writes the flight log: channels of flat records and an ``/events`` channel, as MCAP.

    :param path: output ``.mcap`` file (created/truncated; its directory must exist).
    :param flush_interval_s: period [s] of chunk close + ``os.fsync``: the data loss bound on
        a crash, together with the drain period.
    :param clock: monotonic clock [s] that paces the flush interval (injectable for tests).
    :param max_buffered_records: per-channel bound of records kept while the file cannot be
        written (oldest dropped first); also bounds one drain's worth of records per channel.
    :param epoch_ns: UTC time [ns since 1970] of ``t_s = 0``: the MCAP log and publish times
        are ``epoch_ns + t_s``, so viewers (Foxglove, PlotJuggler) show the date of the flight;
        the records keep the simulated/mission time ``t_s`` as a field. Default: the wall
        clock when the recorder is created (the flight's clocks start at 0 there).
    :raises OSError: if the file cannot be created (a setup fault, reported to the caller).
    """

    def __init__(
        self,
        path: Path,
        flush_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        max_buffered_records: int = 60_000,
        epoch_ns: int | None = None,
    ) -> None:
        if flush_interval_s <= 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        if max_buffered_records < 1:
            raise ValueError(f"max_buffered_records must be >= 1, got {max_buffered_records}")
        self.path = Path(path)
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._max_buffered = max_buffered_records
        self._file = io.FileIO(self.path, "w")  # raw: our write() calls are the system calls
        self._stage = _StagingStream()
        self._writer = Writer(
            self._stage,  # type: ignore[arg-type]
            compression=_COMPRESSION,
            use_chunking=_CHUNK_CLOSE_AVAILABLE,
            chunk_size=4 * 1024 * 1024,
        )
        self._writer.start(profile="", library="aerial-companion recorder")
        self._channels: dict[str, Channel] = {}
        self._unwritten = b""  # staged bytes a failed write left behind (retried first)
        self._in_writer = 0  # records encoded since the last commit (the open chunk)
        # committed chunks not yet in the file: [bytes of _unwritten up to the end of the
        # Chunk record, records in it]
        self._chunk_ends: deque[list[int]] = deque()
        self._records_written = 0
        self._records_dropped = 0
        self._write_errors = 0
        self._last_error: str | None = None
        self._bytes_written = 0
        self._last_warn_s = -math.inf
        self._failing = False
        self._fault_episodes = 0
        self._closed = False
        self._next_commit_s = self._clock() + flush_interval_s
        self._events = self.channel(
            EVENTS_TOPIC, {"kind": str, "text": str}
        )  # extra event fields are allowed by the schema (additionalProperties)
        self._write_out()

    # -- declaring ---------------------------------------------------------------------------

    def channel(self, topic: str, fields: Sequence[str] | Mapping[str, type]) -> Channel:
        """Declare a topic of flat records and return its :class:`Channel`.

        :param topic: MCAP topic, e.g. ``"/arm/joints"``.
        :param fields: field names (``t_s`` may be listed first; it is always the first field),
            or a mapping name -> Python type (``float``, ``int``, ``bool``, ``str``). With plain
            names, the JSON-schema types are inferred from the first record drained.
        :raises ValueError: for a duplicate field name, or a topic re-declared differently.
        :raises RuntimeError: after :meth:`close`.
        """
        if self._closed:
            raise RuntimeError(f"{self.path}: recorder is closed; cannot declare {topic}")
        if isinstance(fields, Mapping):
            names = tuple(fields)
            types: dict[str, str] | None = {n: _JSON_TYPES.get(t, "string") for n, t in fields.items()}
        else:
            names = tuple(fields)
            types = None
        if names[:1] == (_TIME_FIELD,):
            names = names[1:]
            if types is not None:
                types.pop(_TIME_FIELD, None)
        if len(set(names)) != len(names) or _TIME_FIELD in names:
            raise ValueError(f"{topic}: duplicate field names in {list(fields)}")
        existing = self._channels.get(topic)
        if existing is not None:
            if existing.fields != names:
                raise ValueError(
                    f"{topic}: already declared with fields {list(existing.fields)}, got {list(names)}"
                )
            return existing
        chan = Channel(topic, names, types)
        self._channels[topic] = chan
        return chan

    def event(self, t_s: float, kind: str, text: str, **fields: Any) -> None:
        """Record an event on ``/events``: phase change, fault, warning.

        :param t_s: time [s] on the same clock as the other records.
        :param kind: short machine-readable kind, e.g. ``"phase"``, ``"fault"``, ``"warning"``.
        :param text: human-readable message.
        :param fields: extra flat values (stored as extra JSON keys).
        """
        self._events._buf.append((t_s, (kind, text), fields))

    # -- writing -----------------------------------------------------------------------------

    def drain(self) -> None:
        """Encode everything buffered into the MCAP file; fsync every ``flush_interval_s``.

        Called from the log loop (~50 Hz). Never raises ``OSError``: write faults are counted
        in :meth:`health` and retried on the next drain.
        """
        if self._closed:
            return
        self._drain(commit=self._clock() >= self._next_commit_s)

    def _drain(self, commit: bool) -> None:
        for chan in self._channels.values():
            buf = chan._buf
            n = len(buf)
            if n == 0:
                continue
            batch = buf[:n]
            del buf[:n]  # appends racing with us stay in the list for the next drain
            pending = chan._pending
            overflow = len(pending) + n - self._max_buffered
            if overflow > 0:
                self._records_dropped += overflow
                drop_old = min(overflow, len(pending))
                for _ in range(drop_old):
                    pending.popleft()
                if overflow > drop_old:
                    batch = batch[overflow - drop_old :]
            pending.extend(batch)
        if self._unwritten and not self._retry_unwritten():
            return  # the file still fails: keep everything queued (bounded), retry next drain
        for chan in self._channels.values():
            if chan._pending:
                self._encode_channel(chan)
        if commit:
            self._commit()
        else:
            self._write_out()

    def _encode_channel(self, chan: Channel) -> None:
        pending = chan._pending
        if chan._channel_id is None:
            self._register(chan, pending[0])
        cid = chan._channel_id
        assert cid is not None
        names = (_TIME_FIELD, *chan.fields)
        nvalues = len(chan.fields)
        is_events = chan.topic == EVENTS_TOPIC
        # Records of plain finite numbers (nearly all of them) are formatted straight into
        # the JSON text json.dumps gives: %r of a float or int is the repr json writes.
        fmt = None if is_events else _record_format(names)
        number_types = _NUMBER_TYPES
        isfinite = math.isfinite
        add = self._writer.add_message
        seq = chan._seq
        while pending:
            item = pending.popleft()
            t_s, values = item[0], item[1]
            if len(values) != nvalues:
                self._records_dropped += 1
                self._warn(f"{chan.topic}: record with {len(values)} values, expected {nvalues}; dropped")
                continue
            row = (t_s, *values)
            data = None
            # a NaN or an infinity anywhere makes the sum non-finite (then: the general path)
            if fmt is not None and number_types.issuperset(map(type, row)):
                try:
                    if isfinite(sum(row)):
                        data = (fmt % row).encode()
                except OverflowError:  # an int too large for a float: the general path
                    pass
            if data is None:
                record = dict(zip(names, row, strict=True))
                if is_events and len(item) > 2:
                    for key, value in item[2].items():
                        record.setdefault(key, value)
                data = _encode(record)
            try:
                ns = _ns(float(t_s), self.epoch_ns)
            except (TypeError, ValueError):
                self._records_dropped += 1
                continue
            seq += 1
            add(cid, log_time=ns, data=data, publish_time=ns, sequence=seq)
            self._in_writer += 1
        chan._seq = seq

    def _register(self, chan: Channel, first: tuple[Any, ...]) -> None:
        """Register the channel's JSON schema, with types from the declaration or ``first``."""
        if chan.types is None:
            values = first[1] if len(first[1]) == len(chan.fields) else (0.0,) * len(chan.fields)
            chan.types = {n: _json_type(v) for n, v in zip(chan.fields, values, strict=True)}
        properties: dict[str, dict[str, str]] = {_TIME_FIELD: {"type": "number", "description": "time [s]"}}
        for name in chan.fields:
            properties[name] = {"type": chan.types.get(name, "number")}
        schema = {
            "title": chan.topic,
            "type": "object",
            "properties": properties,
            "required": list(properties),
            "additionalProperties": chan.topic == EVENTS_TOPIC,
        }
        schema_name = chan.topic.strip("/").replace("/", ".") or "root"
        sid = self._writer.register_schema(
            name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
        )
        chan._channel_id = self._writer.register_channel(
            topic=chan.topic,
            message_encoding="json",
            schema_id=sid,
            metadata={"fields": ",".join(properties)},
        )

    def _commit(self) -> None:
        """Close the open chunk, write it, fsync; schedule the next commit.

        The chunk's records count as written once the bytes of its Chunk record reached the
        file, even if its message indexes after it did not (a disk that filled in between):
        :func:`read_log` reads them, so they are not dropped.
        """
        self._next_commit_s = self._clock() + self.flush_interval_s
        if _CHUNK_CLOSE_AVAILABLE:
            self._writer.flush()
        data = self._stage.take()
        if self._in_writer:
            self._chunk_ends.append([len(self._unwritten) + _first_record_length(data), self._in_writer])
            self._in_writer = 0
        self._unwritten += data
        if not self._unwritten or self._retry_unwritten():
            self._fsync()

    def _write_out(self) -> bool:
        """Move staged bytes into the file; on failure keep them for a retry. True if all went."""
        data = self._stage.take()
        if not data:
            return True
        self._unwritten += data
        return self._retry_unwritten()

    def _retry_unwritten(self) -> bool:
        data = self._unwritten
        view = memoryview(data)
        done = 0
        try:
            while done < len(data):
                n = self._file.write(view[done:])
                if n is None or n <= 0:  # raw files return None when they would block
                    raise OSError("file write wrote nothing")
                done += n
        except OSError as exc:
            self._unwritten = data[done:]
            self._bytes_written += done
            self._written_through(done)
            self._fault("write", exc)
            return False
        self._unwritten = b""
        self._bytes_written += done
        self._written_through(done)
        if not _CHUNK_CLOSE_AVAILABLE:  # pragma: no cover - old mcap: every message is out
            self._records_written += self._in_writer
            self._in_writer = 0
        if self._failing:
            self._failing = False
            text = (f"writing works again after {self._write_errors} failed attempts; "
                    f"{self._records_dropped} records dropped so far")
            _log.warning("recorder %s: %s", self.path, text)
            self.event(self._clock(), "warning", f"flight log: {text}", records_dropped=self._records_dropped)
        return True

    def _written_through(self, done: int) -> None:
        """``done`` more bytes of ``_unwritten`` reached the file: count the chunks they end."""
        ends = self._chunk_ends
        for end in ends:
            end[0] -= done
        while ends and ends[0][0] <= 0:
            self._records_written += ends.popleft()[1]

    def _fsync(self) -> None:
        try:
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._fault("fsync", exc)

    def _fault(self, what: str, exc: OSError) -> None:
        """Count a failed write/fsync/close; warn once when writing starts failing."""
        self._write_errors += 1
        self._last_error = f"{what}: {exc}"
        if self._failing:
            return  # the same episode: counted, not warned again
        self._failing = True
        self._fault_episodes += 1
        text = (f"{what} failed ({exc}); the flight goes on, up to {self._max_buffered} records "
                "per topic are kept in memory (oldest dropped first) and written when the disk "
                "takes them again")
        _log.warning("recorder %s: %s", self.path, text)
        self.event(self._clock(), "warning", f"flight log: {text}", errno=exc.errno)

    def _warn(self, text: str) -> None:
        now = self._clock()
        if now - self._last_warn_s >= _WARN_PERIOD_S:
            self._last_warn_s = now
            _log.warning("recorder %s: %s [errors=%d dropped=%d]", self.path, text,
                         self._write_errors, self._records_dropped)

    def close(self) -> None:
        """Drain, write the summary and footer (a complete, indexed MCAP), fsync and close.

        Idempotent. Never raises ``OSError``: if the file cannot be completed it stays a valid
        footer-less MCAP that :func:`read_log` reads up to its last complete chunk.
        """
        if self._closed:
            return
        self._drain(commit=True)
        if not self._unwritten:
            self._writer.finish()
            self._write_out()
            self._fsync()
        if self._unwritten:  # the disk never took them: what is still held is lost
            lost = self._held()
            self._records_dropped += lost
            self._in_writer = 0
            self._chunk_ends.clear()
            for chan in self._channels.values():
                chan._pending.clear()
            _log.warning("recorder %s: closed with %d records not written (%s); the file is "
                         "readable up to its last complete chunk", self.path, lost, self._last_error)
        self._closed = True
        try:
            self._file.close()
        except OSError as exc:
            self._fault("close", exc)
        for chan in self._channels.values():
            # appends after close go nowhere (bounded memory) instead of growing a list forever
            chan._buf = deque(maxlen=0)  # type: ignore[assignment]

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _held(self) -> int:
        """Records in memory: hot buffers, retry queues, the open chunk, unwritten chunks."""
        return (self._in_writer + sum(n for _, n in self._chunk_ends)
                + sum(len(c._buf) + len(c._pending) for c in self._channels.values()))

    def health(self) -> RecorderHealth:
        """Counters: records written/buffered/dropped, write errors, last error, bytes."""
        return RecorderHealth(
            records_written=self._records_written,
            records_buffered=self._held(),
            records_dropped=self._records_dropped,
            write_errors=self._write_errors,
            last_error=self._last_error,
            bytes_written=self._bytes_written,
            failing=self._failing,
            fault_episodes=self._fault_episodes,
        )

    def summary(self) -> dict[str, int | bool | str | None]:
        """Flat figures of the log's health for ``summary.json``.

        ``log_write_errors``: failed write/fsync/close attempts; ``log_fault_episodes``:
        times writing started failing; ``records_dropped``: records that never reached the
        file (queue overflow while the disk was full, malformed, or still held at close);
        ``records_written``; ``log_failing``: the last attempt failed; ``log_last_error``.
        """
        h = self.health()
        return {
            "log_write_errors": h.write_errors,
            "log_fault_episodes": h.fault_episodes,
            "records_dropped": h.records_dropped,
            "records_written": h.records_written,
            "log_failing": h.failing,
            "log_last_error": h.last_error,
        }


# -- reading ---------------------------------------------------------------------------------


_MCAP_MAGIC = b"\x89MCAP0\r\n"

MAX_LOG_RECORD_BYTES = 256 << 20
"""Largest record (a chunk, compressed) :func:`read_log` reads [bytes]; the recorder writes
chunks of about 4 MiB."""
MAX_LOG_CHUNK_BYTES = 64 << 20
"""Largest decompressed chunk [bytes]."""
MAX_LOG_DATA_BYTES = 512 << 20
"""Most decompressed chunk bytes in one log [bytes] (a 50 s simulated flight has ~15 MiB)."""
MAX_LOG_MESSAGES = 2_000_000
"""Most messages in one log (a 50 s simulated flight has ~25,000)."""
_ZSTD_MAX_WINDOW = 1 << 25  # [bytes]: the recorder's chunks need at most their own size

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_DATA_END = 0x0F
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")


class LogReadError(ValueError):
    """A flight log cannot be read: not an MCAP file, corrupt, or beyond a reader bound.
    ``str(err)`` is one line naming the file."""


_Msg = tuple[McapSchema | None, McapChannel, bytes | bytearray]


def _decompress(compression: str, data: bytes, size: int, where: str) -> bytes | bytearray:
    """A chunk's records, decompressed into a buffer of its declared ``size`` (bounded by
    :data:`MAX_LOG_CHUNK_BYTES` before this is called): more or fewer bytes are an error."""
    if compression == "":
        out: bytes | bytearray = data
        got = len(data)
    elif compression == "zstd":
        try:
            import zstandard
        except ImportError as err:  # pragma: no cover - zstandard comes with the recorder
            raise LogReadError(f"{where}: zstd compression, but zstandard is not installed") from err
        out = bytearray(size + 1)
        view = memoryview(out)
        got = 0
        try:
            dctx = zstandard.ZstdDecompressor(max_window_size=_ZSTD_MAX_WINDOW)
            with dctx.stream_reader(io.BytesIO(data), read_across_frames=True) as reader:
                while got <= size:
                    n = reader.readinto(view[got : min(size + 1, got + (1 << 20))])
                    if not n:
                        break
                    got += n
        except zstandard.ZstdError as err:
            raise LogReadError(f"{where}: corrupt zstd data ({_short(err)})") from err
        finally:
            view.release()
        del out[got:]
    else:
        raise LogReadError(f"{where}: compression {compression[:40]!r} is not supported (zstd or none)")
    if got != size:
        text = f"more than {size}" if got > size else str(got)
        raise LogReadError(f"{where}: {text} bytes of records, not the {size} its header says")
    return out


def _short(err: Exception, limit: int = 200) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Limits:
    """Counters of one :func:`read_log` against the ``MAX_LOG_*`` bounds."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data_bytes = 0
        self.messages = 0

    def chunk(self, size: int, offset: int) -> None:
        if size > MAX_LOG_CHUNK_BYTES:
            raise LogReadError(f"{self.path}: chunk at byte {offset}: {size} bytes decompressed, more than "
                               f"the {MAX_LOG_CHUNK_BYTES} this reader takes")
        self.data_bytes += size
        if self.data_bytes > MAX_LOG_DATA_BYTES:
            raise LogReadError(f"{self.path}: more than {MAX_LOG_DATA_BYTES} bytes of decompressed data, "
                               "the most this reader takes")

    def message(self) -> None:
        self.messages += 1
        if self.messages > MAX_LOG_MESSAGES:
            raise LogReadError(f"{self.path}: more than {MAX_LOG_MESSAGES} messages, "
                               "the most this reader takes")


def _body_records(
    body: bytes | bytearray, where: str, schemas: dict[int, McapSchema], channels: dict[int, McapChannel],
    limits: _Limits, in_chunk: bool,
) -> Iterator[tuple[int, int, int]]:
    """``(opcode, start, end)`` of each record in ``body`` (a chunk's records); schema and
    channel records are registered on the way, a record past the end is an error."""
    pos = 0
    n = len(body)
    while pos < n:
        if n - pos < 9:
            raise LogReadError(f"{where}: a record cut short at byte {pos} of the chunk")
        op, length = _RECORD_HEAD.unpack_from(body, pos)
        start = pos + 9
        end = start + length
        if end > n:
            raise LogReadError(f"{where}: a record of {length} bytes at byte {pos} runs past the chunk's end")
        if in_chunk and op not in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
            raise LogReadError(f"{where}: record opcode 0x{op:02x} at byte {pos} is not allowed in a chunk")
        yield op, start, end
        pos = end


def _register_record(op: int, record: bytes | bytearray, schemas: dict[int, McapSchema],
                     channels: dict[int, McapChannel]) -> None:
    """Schema and channel records (parsed by the mcap package from a bounded buffer)."""
    stream = ReadDataStream(io.BytesIO(record))
    if op == _OP_SCHEMA:
        schema = McapSchema.read(stream)
        schemas[schema.id] = schema
    else:
        channel = McapChannel.read(stream)
        channels[channel.id] = channel


def _records_in(
    body: bytes | bytearray, where: str, schemas: dict[int, McapSchema], channels: dict[int, McapChannel],
    limits: _Limits, in_chunk: bool,
) -> Iterator[_Msg]:
    for op, start, end in _body_records(body, where, schemas, channels, limits, in_chunk):
        if op == _OP_MESSAGE:
            if end - start < _MESSAGE_HEAD.size:
                raise LogReadError(f"{where}: a message record of {end - start} bytes")
            limits.message()
            (channel_id,) = struct.unpack_from("<H", body, start)
            chan = channels.get(channel_id)
            if chan is not None:
                yield schemas.get(chan.schema_id), chan, body[start + _MESSAGE_HEAD.size : end]
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            try:
                _register_record(op, body[start:end], schemas, channels)
            except (McapError, struct.error, ValueError, EOFError) as exc:
                raise LogReadError(f"{where}: a corrupt {'schema' if op == _OP_SCHEMA else 'channel'} "
                                   f"record ({type(exc).__name__})") from exc


def _log_messages(f: BinaryIO, path: Path, size: int, tail: list[str]) -> Iterator[_Msg]:
    """The messages of a recorder log in file order, read with bounds on every length.

    A top-level record that runs past the end of the file is the tail of a log whose writer
    died: reading stops there and ``tail`` gets one line saying so. Everything else that is
    wrong (not MCAP, a corrupt chunk, a bound exceeded) raises :class:`LogReadError`.
    """
    head = f.read(len(_MCAP_MAGIC))
    if head != _MCAP_MAGIC:
        if len(head) < len(_MCAP_MAGIC) and _MCAP_MAGIC.startswith(head):  # the writer died at once
            tail.append(f"{path}: empty or cut before the end of the MCAP magic ({size} bytes): no records")
            return
        raise LogReadError(f"{path}: not an MCAP file (it starts with {head[:8]!r})")
    schemas: dict[int, McapSchema] = {}
    channels: dict[int, McapChannel] = {}
    limits = _Limits(path)
    offset = len(_MCAP_MAGIC)
    while True:
        if size - offset < 9:
            tail.append(f"{path}: read up to a truncated tail at byte {offset} of {size} "
                        "(no footer: the writer did not close the file)")
            return
        op, length = _RECORD_HEAD.unpack(f.read(9))
        if length > size - offset - 9:
            tail.append(f"{path}: read up to a truncated tail at byte {offset} of {size} (a record of "
                        f"{length} bytes that the file does not hold: the writer did not finish it)")
            return
        if op in (_OP_FOOTER, _OP_DATA_END):
            return  # the summary section repeats what the data section had
        if length > MAX_LOG_RECORD_BYTES:
            raise LogReadError(f"{path}: record at byte {offset}: {length} bytes, more than the "
                               f"{MAX_LOG_RECORD_BYTES} this reader takes")
        where = f"{path}: record at byte {offset}"
        if op in (_OP_CHUNK, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
            body = f.read(length)
            if len(body) != length:
                raise LogReadError(f"{where}: the file shrank while it was read")
            if op == _OP_CHUNK:
                yield from _chunk_messages(body, offset, f"{path}: chunk at byte {offset}", schemas, channels,
                                           limits)
            else:
                yield from _records_in(_RECORD_HEAD.pack(op, length) + body, where, schemas, channels,
                                       limits, in_chunk=False)
        else:
            f.seek(length, io.SEEK_CUR)  # header, indexes, attachments, metadata: not needed
        offset += 9 + length


def _chunk_messages(body: bytes, offset: int, where: str, schemas: dict[int, McapSchema],
                    channels: dict[int, McapChannel], limits: _Limits) -> Iterator[_Msg]:
    if len(body) < _CHUNK_HEAD.size:
        raise LogReadError(f"{where}: a chunk record of {len(body)} bytes")
    _start, _end, size, crc, name_len = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    if name_len > 64 or pos + name_len + 8 > len(body):
        raise LogReadError(f"{where}: a corrupt chunk header (compression name of {name_len} bytes)")
    compression = body[pos : pos + name_len].decode("utf-8", "replace")
    pos += name_len
    (data_len,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if data_len > len(body) - pos:
        raise LogReadError(f"{where}: {data_len} bytes of records declared, "
                           f"the chunk holds {len(body) - pos}")
    limits.chunk(size, offset)
    records = _decompress(compression, body[pos : pos + data_len], size, where)
    if crc != 0 and zlib.crc32(records) != crc:
        raise LogReadError(f"{where}: CRC mismatch of the decompressed records")
    yield from _records_in(records, where, schemas, channels, limits, in_chunk=True)


def _fields_of(schema: McapSchema | None) -> list[str]:
    if schema is None or schema.encoding != "jsonschema":
        return []
    try:
        props = json.loads(schema.data).get("properties", {})
    except (ValueError, AttributeError):
        return []
    return list(props) if isinstance(props, dict) else []


def _column(values: list[Any]) -> np.ndarray:
    """A column as the narrowest array: bool, float (missing/null -> NaN), else str (object
    when the strings are so long that a fixed-width array would exceed
    :data:`_MAX_TEXT_ARRAY_BYTES`)."""
    # the values are JSON's (None, bool, int, float, str, list, dict): their exact types decide
    types = {type(v) for v in values}
    if types == {bool}:
        return np.asarray(values, dtype=bool)
    if types <= {int, float, type(None)}:
        try:
            if types == {int}:
                return np.asarray(values, dtype=np.int64)
            if type(None) in types:
                return np.asarray([np.nan if v is None else v for v in values], dtype=float)
            return np.asarray(values, dtype=float)
        except OverflowError:  # an integer beyond int64 and float: kept as text
            pass
    texts = ["" if v is None else str(v) for v in values]
    widest = max((len(t) for t in texts), default=0)
    if widest * 4 * len(texts) > _MAX_TEXT_ARRAY_BYTES:
        return np.asarray(texts, dtype=object)
    return np.asarray(texts, dtype=str)


_MAX_TEXT_ARRAY_BYTES = 64 << 20
MAX_LOG_FIELDS = 256
"""Most fields of one topic."""
MAX_LOG_CELLS = 20_000_000
"""Most values (records x fields, over all topics) :func:`read_log` holds; the app logs about
22,000 a second of flight, so about 15 minutes."""


def read_log(path: Path | str, warnings: list[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Read a recorder log: ``{topic: {field: column}}`` in file (= record) order.

    Reads the file's records in order with a bound on every length and count (``MAX_LOG_*``:
    a zstd bomb or a corrupt length is refused, not allocated), up to the footer, or up to
    the truncated tail of a file whose writer was killed (then one line about it goes to
    ``warnings``, if given, and to :mod:`logging`).
    :raises OSError: if the file cannot be opened. :raises LogReadError: (one line) if it is
    not a regular file, not an MCAP file, corrupt, or beyond a bound.
    Columns: float (JSON ``null`` -> NaN), int, bool or str arrays. Channels whose messages are
    not JSON are skipped.
    """
    path = Path(path)
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise LogReadError(f"{path}: not a regular file (a flight log is an .mcap file)")
    tail: list[str] = []
    columns: dict[str, dict[str, list[Any]]] = {}  # topic -> field -> values, one per record
    counts: dict[str, int] = {}
    cells = 0
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with open(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise LogReadError(f"{path}: not a regular file (a flight log is an .mcap file)")
        for schema, chan, data in _log_messages(f, path, st.st_size, tail):
            if chan.message_encoding != "json":
                continue
            try:
                record = json.loads(data)
            except (ValueError, RecursionError):
                continue
            if not isinstance(record, dict):
                continue
            cols = columns.get(chan.topic)
            if cols is None:
                cols = columns[chan.topic] = {name: [] for name in _fields_of(schema)[:MAX_LOG_FIELDS]}
                counts[chan.topic] = 0
            n = counts[chan.topic]
            complete = len(record) == len(cols)
            for key, value in record.items():
                col = cols.get(key)
                if col is None:
                    if len(cols) >= MAX_LOG_FIELDS:
                        raise LogReadError(f"{path}: topic {chan.topic[:80]!r} has more than "
                                           f"{MAX_LOG_FIELDS} fields, the most this reader takes")
                    col = cols[key] = [None] * n
                    cells += n
                    complete = False
                col.append(value)
            if not complete:
                for col in cols.values():
                    if len(col) == n:
                        col.append(None)
            n += 1
            counts[chan.topic] = n
            cells += len(cols)
            if cells > MAX_LOG_CELLS:
                raise LogReadError(f"{path}: more than {MAX_LOG_CELLS} values, the most this reader "
                                   "holds (about 15 minutes of flight)")
    for line in tail:
        _log.info("%s", line)
    if warnings is not None:
        warnings.extend(tail)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, cols in columns.items():
        out[topic] = {}
        for name in list(cols):
            out[topic][name] = _column(cols.pop(name))  # each list freed once it is an array
    return out
