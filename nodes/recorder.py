"""The recorder role: everything published on a run's keys, written to one MCAP file.

Layout of the file (``profile="kust"``):

- one channel per key, topic = the key, message encoding ``"msgpack"``, schema = the message type's
  JSON schema (schema name = the type name, e.g. ``kust.TaskResult/1``, encoding ``"jsonschema"``);
  payloads are the bytes exactly as received; ``log_time`` is the receive time (ns since the Unix
  epoch, non-decreasing in file order), ``publish_time`` the header's ``send_time_ns`` and
  ``sequence`` the header's ``seq`` (mod 2**32);
- a payload that fails validation (undecodable, wrong type for its key, key detail or run id not
  matching its header, no message type for the key) is still written, raw, to the channel
  ``kust/<run>/rejected/raw/<original key>`` (message encoding ``"application/octet-stream"``, no
  schema, channel metadata ``original_key`` and ``error``), and counted;
- liveliness changes of ``kust/<run>/alive/**`` are written as ``kust.LivelinessChange/1`` messages on
  the channel ``kust/<run>/alive`` (the recorder's own header and sequence);
- metadata records: ``kust.recording`` at start (run id, recorder config, package versions, layout),
  ``kust.run_config`` when the run's RunConfig message arrives (profile, resolved config, versions as
  JSON), and ``kust.counts`` at the end (messages written and rejected per key, as JSON). A file
  without ``kust.counts`` (or without an MCAP footer) was not finished: its recorder died.
- a recorder started again after the first one died (option ``continues``: the file it continues, and
  ``part``: 1, 2, ...) writes a file of its own from the moment it subscribes: its ``kust.recording``
  names ``continues`` and ``part``, and it copies the earlier file's ``kust.run_config`` (with
  ``copied_from``), so each part says which run and config it belongs to. Only the chain of files
  together holds the run, less what was sent while no recorder was live.

Chunks are zstd-compressed, closed at ``chunk_size`` bytes (default 256 KiB) or ``flush_interval_s``
after their first message (default 1 s), and written straight to the OS (no user-space buffer), so a
killed recorder loses at most the open chunk.

Zenoh callbacks do nothing here: samples go into bounded FIFO channels (a full channel blocks the
zenoh thread, which pushes back on BLOCK publishers instead of dropping). The role's loop takes them and
hands them in batches to a writer process (spawned; option ``writer_process``, default true) that
validates and writes, so receiving and writing run on two cores. ``kust.counts`` also holds the CPU
seconds of both (``receiver_cpu_s``, ``writer_cpu_s``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import signal
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import Iterator, Optional

from mcap.records import Channel, DataEnd, Footer, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

import messages

log = logging.getLogger("kust.recorder")

FORMAT = "kust.recording/1"
RAW_ENCODING = "application/octet-stream"
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_FLUSH_INTERVAL_S = 1.0
VERSION_PACKAGES = ("kust", "eclipse-zenoh", "mcap", "msgpack", "zstandard")


def package_versions() -> dict:
    """Versions of the packages that make a recording (and of Python)."""
    out = {"python": sys.version.split()[0]}
    for name in VERSION_PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _cpu_s() -> float:
    """CPU time (user + system) of this process so far, all threads."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def rejected_topic(run_id: str, key: str) -> str:
    """The channel where raw payloads rejected on ``key`` are kept."""
    return f"kust/{run_id}/rejected/raw/{key}"


RAW_KEEP_BYTES = 64 * 1024
"""At most this many bytes of a rejected payload are written (the error says how large it was)."""


def classify(prefix: str, key: str, payload: bytes):
    """``(message, None)`` when ``payload`` is a valid message for ``key`` (under ``prefix`` =
    ``kust/<run>/``: type, run id and key detail agree), else ``(None, error text)``."""
    if not key.startswith(prefix):
        return None, f"key {key!r} is not under {prefix}"
    cls = messages.type_for_key(key)
    if cls is None:
        return None, f"no message type has a key like {key!r}"
    try:
        msg = messages.decode(payload, expected=cls)
        messages.check_key(key, msg)
    except messages.MessageError as exc:
        return None, str(exc)
    return msg, None


class _DirectFile:
    """A write-only file that hands every write to the OS (the mcap Writer would buffer a raw file)."""

    def __init__(self, path: str):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class RunRecorder:
    """The pure writer: validates each payload against its key and writes it to the MCAP file.

    ``write(key, payload, log_time_ns)`` returns True when the payload was a valid message for its key
    (written on the key's channel), False when it was written raw to the rejected channel. ``close``
    writes the counts (plus ``metadata``, a dict of str -> JSON-able) and finishes the file.
    """

    def __init__(self, path: str, run_id: str, *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval_s: Optional[float] = DEFAULT_FLUSH_INTERVAL_S, recorder_config: Optional[dict] = None,
                 node_id: str = "recorder", continues: str = "", part: int = 0):
        if not messages.is_ident(run_id):
            raise ValueError(f"run id: expected an id without '/', '*', '$', '?', '#' or spaces, got {run_id!r}")
        self.path = str(path)
        self.run_id = run_id
        self._prefix = f"kust/{run_id}/"
        self._file = _DirectFile(self.path)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="kust", library=f"kust {package_versions()['kust']}")
        self._flush_interval_ns = None if flush_interval_s is None else int(flush_interval_s * 1e9)
        self._pending_since_ns: Optional[int] = None  # log time of the first message of the open chunk
        self._file_pos = self._file.tell()
        self._schemas: dict = {}  # type name -> schema id
        self._channels: dict = {}  # topic -> channel id
        self._raw_seq: Counter = Counter()
        self._last_log_ns = 0
        self.written: Counter = Counter()  # key -> valid messages written
        self.rejected: Counter = Counter()  # key -> raw payloads written to the rejected channel
        self.first_errors: dict = {}  # key -> first rejection error
        self.liveliness_changes = 0
        self.run_config_seen = False
        self._alive_seq = messages.Sequencer(run_id, node_id)
        self._closed = False
        self._cpu0 = _cpu_s()
        self._writer.add_metadata("kust.recording", {
            "format": FORMAT, "run_id": run_id, "started_ns": str(time.time_ns()),
            "recorder": json.dumps(recorder_config or {}, sort_keys=True, default=str),
            "versions": json.dumps(package_versions(), sort_keys=True),
            "liveliness": f"channel kust/{run_id}/alive ({messages.LivelinessChange.TYPE})",
            "rejected": f"channels kust/{run_id}/rejected/raw/<original key> ({RAW_ENCODING})",
            "chunk_size": str(chunk_size), "flush_interval_s": str(flush_interval_s),
            "part": str(int(part)), "continues": str(continues or ""),
        })
        if continues:
            earlier = previous_run_config(continues)
            if earlier is not None:
                self._writer.add_metadata("kust.run_config", {**earlier, "copied_from": str(continues)})

    # -- channels ------------------------------------------------------------------------------------
    def _channel_for(self, topic: str, cls) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(cls.TYPE)
            if sid is None:
                sid = self._writer.register_schema(name=cls.TYPE, encoding="jsonschema", data=messages.schema_bytes(cls))
                self._schemas[cls.TYPE] = sid
            cid = self._writer.register_channel(topic=topic, message_encoding="msgpack", schema_id=sid,
                                                metadata={"type": cls.TYPE})
            self._channels[topic] = cid
        return cid

    def _raw_channel_for(self, key: str, error: str) -> int:
        topic = rejected_topic(self.run_id, key)
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(topic=topic, message_encoding=RAW_ENCODING, schema_id=0,
                                                metadata={"original_key": key, "error": error[:500]})
            self._channels[topic] = cid
        return cid

    # -- writing ---------------------------------------------------------------------------------------
    def classify(self, key: str, payload: bytes):
        """``(message, None)`` for a valid payload on its key, else ``(None, error text)``."""
        return classify(self._prefix, key, payload)

    def write(self, key: str, payload: bytes, log_time_ns: Optional[int] = None) -> bool:
        """Validate and write one received payload; True if it was a valid message for ``key``."""
        payload = bytes(payload)
        msg, error = classify(self._prefix, key, payload)
        if isinstance(msg, messages.LivelinessChange):  # that channel is the recorder's own record of tokens
            msg, error = None, "LivelinessChange: published by another node; only the recorder writes the alive channel"
        if msg is not None:
            self.write_valid(key, type(msg), payload, msg.header.seq, msg.header.send_time_ns, log_time_ns, msg)
        else:
            self.reject(key, payload, error, log_time_ns)
        return msg is not None

    def write_valid(self, key: str, cls, payload: bytes, seq: int, send_time_ns: int,
                    log_time_ns: Optional[int] = None, msg=None) -> None:
        """Write a payload already validated as a ``cls`` message for ``key`` (see :func:`classify`)."""
        if self._closed:
            raise RuntimeError("write on a closed RunRecorder")
        now = time.time_ns() if log_time_ns is None else int(log_time_ns)
        log_time = now if now > self._last_log_ns else self._last_log_ns
        self._last_log_ns = log_time
        cid = self._channels.get(key)
        if cid is None:
            cid = self._channel_for(key, cls)
        self._writer.add_message(channel_id=cid, log_time=log_time, data=payload, publish_time=send_time_ns,
                                 sequence=seq & 0xFFFFFFFF)
        self.written[key] += 1
        if cls is messages.RunConfig:
            self._write_run_config(msg if msg is not None else messages.decode(payload, messages.RunConfig))
        self._after_add(log_time)

    def reject(self, key: str, payload: bytes, error: str, log_time_ns: Optional[int] = None) -> None:
        """Write a payload raw to the rejected channel of ``key`` (e.g. a DELETE sample), with ``error``."""
        if self._closed:
            raise RuntimeError("write on a closed RunRecorder")
        now = time.time_ns() if log_time_ns is None else int(log_time_ns)
        log_time = max(now, self._last_log_ns)
        self._last_log_ns = log_time
        payload = bytes(payload)
        if len(payload) > RAW_KEEP_BYTES:  # a hostile payload must not blow up the recording
            error = f"{error} (payload of {len(payload)} bytes; the first {RAW_KEEP_BYTES} kept)"
            payload = payload[:RAW_KEEP_BYTES]
        self._write_raw(key, payload, error, log_time)
        self._after_add(log_time)

    def _write_raw(self, key: str, payload: bytes, error: str, log_time: int) -> None:
        cid = self._raw_channel_for(key, error)
        self._raw_seq[key] += 1
        self._writer.add_message(channel_id=cid, log_time=log_time, data=payload, publish_time=log_time,
                                 sequence=self._raw_seq[key] & 0xFFFFFFFF)
        self.rejected[key] += 1
        self.first_errors.setdefault(key, error)
        if self.rejected[key] <= 3:
            log.warning("rejected a payload on %s (%d bytes): %s", key, len(payload), error)

    def write_liveliness(self, token_key: str, alive: bool, log_time_ns: Optional[int] = None) -> None:
        """Record a liveliness token appearing (alive=True) or going away."""
        parts = str(token_key).split("/")
        role = parts[3] if len(parts) > 4 else ""
        node_id = parts[4] if len(parts) > 4 else ""
        msg = messages.LivelinessChange(header=self._alive_seq.header(), token=str(token_key), alive=bool(alive),
                                        role=role, node_id=node_id)
        key = messages.key(messages.LivelinessChange, self.run_id)
        now = time.time_ns() if log_time_ns is None else int(log_time_ns)
        log_time = max(now, self._last_log_ns)
        self._last_log_ns = log_time
        self._writer.add_message(channel_id=self._channel_for(key, messages.LivelinessChange), log_time=log_time,
                                 data=messages.encode(msg), publish_time=msg.header.send_time_ns,
                                 sequence=msg.header.seq & 0xFFFFFFFF)
        self.liveliness_changes += 1
        self._after_add(log_time)

    def _write_run_config(self, msg) -> None:
        self.run_config_seen = True
        self._writer.add_metadata("kust.run_config", {
            "profile": msg.profile, "config": json.dumps(msg.config, sort_keys=True),
            "versions": json.dumps(msg.versions, sort_keys=True), "message_id": msg.id})

    def _after_add(self, log_time: int) -> None:
        pos = self._file.tell()
        if pos != self._file_pos:  # the writer closed a chunk by size
            self._file_pos = pos
            self._pending_since_ns = None
        elif self._pending_since_ns is None:
            self._pending_since_ns = time.monotonic_ns()

    def flush_if_due(self) -> bool:
        """Close the open chunk if it is older than flush_interval_s; True if a chunk was written."""
        if self._pending_since_ns is None or self._flush_interval_ns is None:
            return False
        if time.monotonic_ns() - self._pending_since_ns < self._flush_interval_ns:
            return False
        return self.flush()

    def flush(self) -> bool:
        """Close the open chunk now (it reaches the OS before this returns)."""
        if self._pending_since_ns is None:
            return False
        # mcap's Writer has no public "close the chunk"; finish() does it, and so does this private hook.
        finalize = getattr(self._writer, "_Writer__finalize_chunk", None)
        if finalize is None:  # pragma: no cover - another mcap version: size-based chunks only
            return False
        finalize()
        self._file_pos = self._file.tell()
        self._pending_since_ns = None
        return True

    @property
    def total_written(self) -> int:
        return sum(self.written.values())

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def counts_metadata(self) -> dict:
        return {"written": json.dumps(dict(sorted(self.written.items()))),
                "rejected": json.dumps(dict(sorted(self.rejected.items()))),
                "first_errors": json.dumps(dict(sorted(self.first_errors.items()))),
                "total_written": str(self.total_written), "total_rejected": str(self.total_rejected),
                "liveliness_changes": str(self.liveliness_changes), "stopped_ns": str(time.time_ns()),
                "writer_cpu_s": f"{_cpu_s() - self._cpu0:.6f}"}

    def close(self, metadata: Optional[dict] = None) -> None:
        """Write the counts (and ``metadata``) and finish the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.flush()  # the last chunk first: in the file, the counts come after every message they count
        data = self.counts_metadata()
        for k, v in (metadata or {}).items():
            data[str(k)] = v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
        self._writer.add_metadata("kust.counts", data)
        self._writer.finish()
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close({"status": "error" if exc[0] else "finished"})


# ----------------------------------------------------------------------------------------------------
# Reading a recording, finished or not.

@dataclass
class RecordingScan:
    """Result of :func:`scan_recording`, filled while its iterator runs.

    ``truncated``: the file ended before the MCAP footer (its writer died, or it is still being
    written); ``problem`` says where and why reading stopped; ``bytes_read`` is the offset of the
    last complete record.
    """

    path: str
    header: Optional[Header] = None
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    metadata: list = field(default_factory=list)  # [(name, dict)] in file order
    n_messages: int = 0
    footer_seen: bool = False
    truncated: bool = False
    problem: str = ""
    bytes_read: int = 0
    file_size: int = 0

    def metadata_named(self, name: str) -> Optional[dict]:
        """The last metadata record called ``name``, or None."""
        found = None
        for n, d in self.metadata:
            if n == name:
                found = d
        return found

    @property
    def finished(self) -> bool:
        """True when the recorder closed the file normally (footer and counts present)."""
        return self.footer_seen and self.metadata_named("kust.counts") is not None


class _CountingStream:
    def __init__(self, fh):
        self._fh = fh
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        self.pos += len(data)
        return data


def scan_recording(path: str, scan: Optional[RecordingScan] = None) -> Iterator[tuple]:
    """Yield ``(channel, mcap message)`` in file order, reading chunk by chunk without the index.

    Works on a file whose writer died: it stops at the first incomplete record and sets
    ``scan.truncated`` (pass a RecordingScan to see it). Schemas, channels and metadata land in
    ``scan`` as they are met.
    """
    scan = scan if scan is not None else RecordingScan(str(path))
    scan.file_size = os.path.getsize(path)
    with open(path, "rb") as fh:
        stream = _CountingStream(fh)
        reader = StreamReader(stream, emit_chunks=False, validate_crcs=True)
        records = reader.records
        last_pos = 0
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # EndOfFile, struct.error, CRC or zstd errors on a torn record
                scan.truncated = True
                scan.problem = _truncation_text(exc, last_pos, scan.file_size)
                break
            last_pos = stream.pos
            scan.bytes_read = last_pos
            if isinstance(record, McapMessage):
                channel = scan.channels.get(record.channel_id)
                if channel is None:
                    scan.truncated = True
                    scan.problem = f"message on unknown channel {record.channel_id} at byte {last_pos}"
                    break
                scan.n_messages += 1
                yield channel, record
            elif isinstance(record, Schema):
                scan.schemas[record.id] = record
            elif isinstance(record, Channel):
                scan.channels[record.id] = record
            elif isinstance(record, Metadata):
                scan.metadata.append((record.name, dict(record.metadata)))
            elif isinstance(record, Header):
                scan.header = record
            elif isinstance(record, Footer):
                scan.footer_seen = True
            elif isinstance(record, DataEnd):
                pass
    if not scan.footer_seen and not scan.truncated:
        scan.truncated = True
        scan.problem = f"no MCAP footer (file of {scan.file_size} bytes ends after a complete record)"


def previous_run_config(path: str) -> Optional[dict]:
    """The ``kust.run_config`` metadata of an earlier recording of the run (finished or not), or None.
    Chunks are skipped undecompressed: the record comes early in the file."""
    try:
        with open(path, "rb") as fh:
            for record in StreamReader(fh, emit_chunks=True, validate_crcs=False).records:
                if isinstance(record, Metadata) and record.name == "kust.run_config":
                    return dict(record.metadata)
    except Exception as exc:  # a missing or torn file: the new part simply has no copy
        log.warning("no kust.run_config copied from %s: %s", path, exc)
    return None


def _truncation_text(exc: Exception, pos: int, size: int) -> str:
    if pos == size:
        return f"no MCAP footer: the file ends after a complete record at byte {size} (its writer did not finish)"
    kind = type(exc).__name__
    return (f"incomplete or damaged record after byte {pos} of {size} ({kind}: {exc}); "
            f"messages up to the last complete chunk were read")


# ----------------------------------------------------------------------------------------------------
# The writer process: the role receives in its own process (with zenoh's threads) and hands batches of
# payloads to a writer process that validates and writes them, so receiving and writing use two cores.

_BATCH = 256


def _writer_main(conn, params: dict) -> None:
    """Body of the writer process: a RunRecorder fed with batches of classified payloads from ``conn``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the role decides when to stop (SIGKILL still kills)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format=f"%(asctime)s %(levelname)s [{params.get('node_id', 'recorder')}-writer] %(name)s: %(message)s")
    try:
        rec = RunRecorder(**params)
    except Exception as exc:
        conn.send_bytes(pickle.dumps(("error", f"{type(exc).__name__}: {exc}")))
        return
    conn.send_bytes(pickle.dumps(("ready",)))
    registry = messages.REGISTRY
    while True:
        if conn.poll(0.05):
            try:
                data = conn.recv_bytes()
            except EOFError:  # the role died: keep what we have, leave the file unfinished (no counts)
                rec.flush()
                return
            for item in pickle.loads(data):
                tag = item[0]
                if tag == "p":
                    rec.write(item[1], item[2], item[3])
                elif tag == "v":
                    rec.write_valid(item[1], registry[item[2]], item[3], item[4], item[5], item[6])
                elif tag == "r":
                    rec.reject(item[1], item[2], item[3], item[4])
                elif tag == "l":
                    rec.write_liveliness(item[1], item[2], item[3])
                elif tag == "close":
                    rec.close(item[1])
                    conn.send_bytes(pickle.dumps(("closed", rec.total_written, rec.total_rejected)))
                    return
        rec.flush_if_due()


class WriterProcess:
    """The role's side of the writer process: same calls as RunRecorder for classified payloads."""

    def __init__(self, **params):
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold zenoh threads
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_writer_main, args=(child, params), name="kust-recorder-writer", daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(120):
            self._proc.kill()
            raise RuntimeError("recorder writer process did not start within 120 s")
        try:
            reply = pickle.loads(self._conn.recv_bytes())
        except EOFError:
            self._proc.join(10)
            raise RuntimeError(f"recorder writer process died at start (exit code {self._proc.exitcode}); "
                               "a script that starts the recorder role must guard its body with "
                               "if __name__ == '__main__' (the writer is a spawned process)") from None
        if reply[0] != "ready":
            self._proc.join(10)
            raise OSError(f"recorder writer: {reply[1]}")
        self._batch: list = []
        self.total_written = 0
        self.total_rejected = 0
        self._closed = False

    def write(self, key, payload, log_time_ns) -> None:
        """A received payload, validated and written in the writer process (RunRecorder.write)."""
        self._batch.append(("p", key, payload, log_time_ns))
        if len(self._batch) >= _BATCH:
            self.send()

    def write_valid(self, key, cls, payload, seq, send_time_ns, log_time_ns) -> None:
        self._batch.append(("v", key, cls.TYPE, payload, seq, send_time_ns, log_time_ns))
        if len(self._batch) >= _BATCH:
            self.send()

    def reject(self, key, payload, error, log_time_ns) -> None:
        self._batch.append(("r", key, payload, error, log_time_ns))
        if len(self._batch) >= _BATCH:
            self.send()

    def write_liveliness(self, token, alive, log_time_ns) -> None:
        self._batch.append(("l", token, alive, log_time_ns))

    def send(self) -> None:
        if self._batch:
            self._conn.send_bytes(pickle.dumps(self._batch, protocol=pickle.HIGHEST_PROTOCOL))
            self._batch = []

    def close(self, metadata=None) -> None:
        if self._closed:
            return
        self._closed = True
        self._batch.append(("close", metadata or {}))
        self.send()
        if self._conn.poll(300):
            reply = pickle.loads(self._conn.recv_bytes())
            self.total_written, self.total_rejected = reply[1], reply[2]
        self._proc.join(30)
        if self._proc.is_alive():  # pragma: no cover - a stuck writer
            self._proc.kill()
        self._conn.close()


class _InProcess:
    """The same calls on a RunRecorder in this process (option writer_process = false)."""

    def __init__(self, **params):
        self.rec = RunRecorder(**params)

    def write(self, key, payload, log_time_ns) -> None:
        self.rec.write(key, payload, log_time_ns)

    def write_valid(self, key, cls, payload, seq, send_time_ns, log_time_ns) -> None:
        self.rec.write_valid(key, cls, payload, seq, send_time_ns, log_time_ns)

    def reject(self, key, payload, error, log_time_ns) -> None:
        self.rec.reject(key, payload, error, log_time_ns)

    def write_liveliness(self, token, alive, log_time_ns) -> None:
        self.rec.write_liveliness(token, alive, log_time_ns)

    def send(self) -> None:
        self.rec.flush_if_due()

    def close(self, metadata=None) -> None:
        self.rec.close(metadata)

    @property
    def total_written(self):
        return self.rec.total_written

    @property
    def total_rejected(self):
        return self.rec.total_rejected


# ----------------------------------------------------------------------------------------------------
# The role.

def run(cfg, stop: threading.Event) -> int:
    """Record everything of run ``cfg.run_id`` until ``stop`` is set; then drain and finish the file.

    Options (cfg.options): ``out`` (path of the .mcap, default recordings/<run>.mcap), ``chunk_size``
    (bytes), ``flush_interval_s``, ``queue`` (FIFO capacity in samples), ``drain_s`` (quiet time that
    ends the drain after stop), ``exit_on_finished`` (stop by itself once RunFinished is recorded),
    ``writer_process`` (default true: MCAP writing in a child process; false: in this process),
    ``continues`` and ``part`` (a recorder that replaces a dead one: the file it continues, its number).

    This process only receives: samples wait in a bounded FIFO (zenoh's thread blocks when it is full,
    pushing back on BLOCK publishers: nothing is dropped) and go, in batches, to the writer process, which
    validates each payload (nodes.recorder.classify) and writes it (RunRecorder.write).
    """
    import zenoh

    from .runtime import open_session

    opts = dict(cfg.options or {})
    out = str(opts.get("out") or os.path.join("recordings", f"{cfg.run_id}.mcap"))
    parent = os.path.dirname(os.path.abspath(out))
    os.makedirs(parent, exist_ok=True)
    chunk_size = int(opts.get("chunk_size", DEFAULT_CHUNK_SIZE))
    flush_interval_s = float(opts.get("flush_interval_s", DEFAULT_FLUSH_INTERVAL_S))
    capacity = int(opts.get("queue", 65536))
    drain_s = float(opts.get("drain_s", 0.5))
    exit_on_finished = bool(opts.get("exit_on_finished", False))
    in_child = bool(opts.get("writer_process", True))
    finished_key = messages.key(messages.RunFinished, cfg.run_id)
    prefix = f"kust/{cfg.run_id}/"

    params = dict(path=out, run_id=cfg.run_id, chunk_size=chunk_size, flush_interval_s=flush_interval_s,
                  recorder_config=cfg.as_dict(), node_id=cfg.node_id, continues=str(opts.get("continues", "") or ""),
                  part=int(opts.get("part", 0)))
    sink = WriterProcess(**params) if in_child else _InProcess(**params)
    status = "finished"
    cpu0 = _cpu_s()
    try:
        with open_session(cfg) as session:
            sub = session.declare_subscriber(messages.run_key(cfg.run_id), zenoh.handlers.FifoChannel(capacity))
            alive = session.liveliness().declare_subscriber(messages.alive_pattern(cfg.run_id),
                                                            zenoh.handlers.FifoChannel(4096), history=True)
            token = session.liveliness().declare_token(messages.alive_key(cfg.run_id, "recorder", cfg.node_id))
            log.info("recording run %s to %s", cfg.run_id, out)
            cpu0 = _cpu_s()
            put = zenoh.SampleKind.PUT
            quiet_since = None
            idle_sleep = 0.0002
            try_recv = sub.try_recv
            clock = time.time_ns
            while True:
                got = 0
                while got < 4096:
                    sample = try_recv()
                    if sample is None:
                        break
                    now = clock()
                    key = str(sample.key_expr)
                    payload = sample.payload.to_bytes()
                    if sample.kind == put:
                        sink.write(key, payload, now)  # validated where it is written (RunRecorder.write)
                        if exit_on_finished and key == finished_key and classify(prefix, key, payload)[0] is not None:
                            stop.set()
                    else:
                        sink.reject(key, payload, "a DELETE sample, not a message", now)
                    got += 1
                while True:
                    change = alive.try_recv()
                    if change is None:
                        break
                    sink.write_liveliness(str(change.key_expr), change.kind == put, clock())
                    got += 1
                if got:
                    quiet_since = None
                    idle_sleep = 0.0002
                    if got < 4096:
                        sink.send()  # the FIFO ran dry: hand over what we have
                    continue
                sink.send()
                if stop.is_set():
                    now_m = time.monotonic()
                    quiet_since = quiet_since or now_m
                    if now_m - quiet_since >= drain_s:
                        break
                    time.sleep(idle_sleep)  # stop is set: Event.wait would return at once
                else:
                    stop.wait(idle_sleep)
                idle_sleep = min(idle_sleep * 2, 0.005)  # idle: back off (each wake-up costs CPU), FIFO holds the burst
            token.undeclare()
            alive.undeclare()
            sub.undeclare()
    except BaseException:
        status = "error"
        raise
    finally:
        sink.close({"status": status, "receiver_cpu_s": f"{_cpu_s() - cpu0:.6f}", "writer_process": str(in_child).lower()})
        log.info("recorded %d messages (%d rejected) to %s", sink.total_written, sink.total_rejected, out)
    return 0


def main(argv=None) -> int:
    """``python -m nodes.recorder --run RUN --out FILE.mcap [node flags]``: the recorder as a process."""
    from .runtime import add_node_args, config_from_args, with_overrides

    parser = argparse.ArgumentParser(prog="kust-recorder", description=main.__doc__)
    add_node_args(parser)
    parser.add_argument("--out", metavar="FILE.mcap", help="output file (default recordings/<run>.mcap)")
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args("recorder", args)
    except ValueError as exc:
        parser.error(str(exc))
    if args.out:
        cfg = with_overrides(cfg, options={**cfg.options, "out": args.out})
    logging.basicConfig(level=getattr(logging, cfg.log_level.upper(), logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return run(cfg, stop)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
