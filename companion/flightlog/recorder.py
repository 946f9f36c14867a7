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

import io
import json
import logging
import math
import os
import struct
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = ["EVENTS_TOPIC", "Channel", "Recorder", "RecorderHealth", "read_log"]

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
        add = self._writer.add_message
        seq = chan._seq
        while pending:
            item = pending.popleft()
            t_s, values = item[0], item[1]
            if len(values) != nvalues:
                self._records_dropped += 1
                self._warn(f"{chan.topic}: record with {len(values)} values, expected {nvalues}; dropped")
                continue
            record = dict(zip(names, (t_s, *values), strict=True))
            if is_events and len(item) > 2:
                for key, value in item[2].items():
                    record.setdefault(key, value)
            try:
                ns = _ns(float(t_s), self.epoch_ns)
            except (TypeError, ValueError):
                self._records_dropped += 1
                continue
            seq += 1
            add(cid, log_time=ns, data=_encode(record), publish_time=ns, sequence=seq)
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


_Msg = tuple[McapSchema | None, McapChannel, McapMessage]
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _indexed_messages(f: BinaryIO) -> list[_Msg]:
    """All messages through the summary/index of a complete file, in file order."""
    reader = make_reader(f)
    if reader.get_summary() is None:
        raise McapError("no summary")
    return list(reader.iter_messages(log_time_order=False))


def _sequential_messages(f: BinaryIO, path: Path) -> list[_Msg]:
    """Read records in file order up to the truncated tail of a file whose writer died."""
    f.seek(0)
    head = f.read(len(_MCAP_MAGIC))
    if len(head) == len(_MCAP_MAGIC) and head != _MCAP_MAGIC:
        raise McapError(f"{path}: not an MCAP file (magic {head!r})")
    f.seek(0)
    schemas: dict[int, McapSchema] = {}
    channels: dict[int, McapChannel] = {}
    out: list[_Msg] = []
    records = StreamReader(f, skip_magic=False).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return out
        except (McapError, struct.error, ValueError, EOFError, IndexError, OSError) as exc:
            # the end-of-data error (EndOfFile) or a record cut by the kill
            _log.info("%s: read up to a truncated tail (%s)", path, type(exc).__name__)
            return out
        if isinstance(record, McapSchema):
            schemas[record.id] = record
        elif isinstance(record, McapChannel):
            channels[record.id] = record
        elif isinstance(record, McapMessage):
            chan = channels.get(record.channel_id)
            if chan is not None:
                out.append((schemas.get(chan.schema_id), chan, record))


def _fields_of(schema: McapSchema | None) -> list[str]:
    if schema is None or schema.encoding != "jsonschema":
        return []
    try:
        props = json.loads(schema.data).get("properties", {})
    except (ValueError, AttributeError):
        return []
    return list(props) if isinstance(props, dict) else []


def _column(values: list[Any]) -> np.ndarray:
    """A column as the narrowest array: bool, float (missing/null -> NaN), else str."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present) and len(present) == len(values):
        return np.asarray(values, dtype=bool)
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        if present and len(present) == len(values) and all(isinstance(v, int) for v in present):
            return np.asarray(values, dtype=np.int64)
        return np.asarray([np.nan if v is None else v for v in values], dtype=float)
    return np.asarray(["" if v is None else str(v) for v in values], dtype=str)


def read_log(path: Path | str) -> dict[str, dict[str, np.ndarray]]:
    """Read a recorder log: ``{topic: {field: column}}`` in file (= record) order.

    Reads through the index of a complete file; for a file whose writer was killed (no summary
    or footer) it falls back to reading records sequentially until the truncated tail.
    :raises OSError: if the file cannot be opened. :raises McapError: if it is not an MCAP file.
    Columns: float (JSON ``null`` -> NaN), int, bool or str arrays. Channels whose messages are
    not JSON are skipped.
    """
    path = Path(path)
    with open(path, "rb") as f:
        try:
            messages = _indexed_messages(f)
        except (McapError, struct.error, ValueError, EOFError, IndexError, KeyError, OSError):
            messages = _sequential_messages(f, path)
    rows: dict[str, list[dict[str, Any]]] = {}
    fields: dict[str, list[str]] = {}
    for schema, chan, msg in messages:
        if chan.message_encoding != "json":
            continue
        try:
            record = json.loads(msg.data)
        except ValueError:
            continue
        if not isinstance(record, dict):
            continue
        if chan.topic not in rows:
            rows[chan.topic] = []
            fields[chan.topic] = _fields_of(schema)
        rows[chan.topic].append(record)
        names = fields[chan.topic]
        if len(record) != len(names) or any(k not in names for k in record):
            names.extend(k for k in record if k not in names)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, recs in rows.items():
        out[topic] = {name: _column([r.get(name) for r in recs]) for name in fields[topic]}
    return out
