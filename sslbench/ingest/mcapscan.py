"""Sequential, damage-tolerant reading of an MCAP file (complete, truncated or partly corrupt).

The file is read front to back, record by record (opcode, length, body), without its summary, so a log
whose writer was killed (no summary, a cut-off last chunk) still yields every message before the
damage. A chunk that fails to decompress, fails its CRC or does not parse is skipped and reported;
reading resumes at the next record. A record cut off by the end of the file ends the scan.

Each :class:`Damage` says whether message data was lost (``lost``): a cut-off or unreadable chunk or
message loses data; a cut-off index or summary record (a writer killed between episodes) does not.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from sslbench.errors import UserError

MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
SQLITE_MAGIC = b"SQLite format 3\x00"


@dataclass
class Damage:
    """Where and why reading stopped or skipped data; ``lost``: message data was lost there.

    ``partial``: for a chunk cut off by the end of the file, the messages of its readable first part
    (decompressed as far as the bytes go). They are not data (no CRC covers them): the readers
    count from them what the cut lost.
    """

    offset: int
    reason: str
    lost: bool = True
    partial: list = field(default_factory=list)


@dataclass
class ScannedMessage:
    """One message with its channel topic, schema name/encoding and the message payload."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    log_time: int
    data: bytes
    decode: Any = None  # a decoder of ``data`` when the storage brings its own (SQLite bags), else None


def _stream(body: bytes):
    from mcap.data_stream import ReadDataStream

    return ReadDataStream(io.BytesIO(body))


@dataclass
class McapScan:
    """Iterate the messages of ``path``; while iterating, ``metadata`` and ``damage`` are filled."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    damage: list[Damage] = field(default_factory=list)
    channels: dict[int, tuple] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if not self.path.is_file():
            raise UserError(f"{self.path}: no such file")
        with open(self.path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            if head == SQLITE_MAGIC[:len(MCAP_MAGIC)]:
                from sslbench.ingest.bagfiles import CONVERT_HINT

                raise UserError(f"{self.path}: a ROS 2 SQLite bag (.db3), not MCAP: ingest it with --ros2 --topics ... "
                                f"({CONVERT_HINT})")
            raise UserError(f"{self.path}: not an MCAP file (bad magic bytes)")

    @property
    def lost_data(self) -> list[Damage]:
        return [d for d in self.damage if d.lost]

    def _records(self, damage: list[Damage]) -> Iterator[tuple[int, int, bytes]]:
        """``(offset, opcode, body)`` of every whole record up to the footer or the first cut-off one."""
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            f.seek(len(MCAP_MAGIC))
            while True:
                offset = f.tell()
                head = f.read(9)
                if not head:
                    damage.append(Damage(offset, "file ends without the MCAP summary (log not closed)", lost=False))
                    return
                if len(head) < 9:
                    lost = head[0] in (OP_CHUNK, OP_MESSAGE, OP_SCHEMA, OP_CHANNEL)
                    damage.append(Damage(offset, f"file ends mid-record at byte {offset} (truncated)", lost=lost))
                    return
                opcode, length = struct.unpack("<BQ", head)
                if length > size - offset - 9:
                    lost = opcode in (OP_CHUNK, OP_MESSAGE, OP_SCHEMA, OP_CHANNEL)
                    what = {OP_CHUNK: "a chunk", OP_MESSAGE: "a message"}.get(opcode, f"a record (opcode {opcode})")
                    cut = Damage(offset, f"file ends inside {what} at byte {offset} (truncated)", lost=lost)
                    if opcode == OP_CHUNK:
                        cut.partial = [f.read()]  # the chunk's bytes up to the cut: parsed by messages()
                    damage.append(cut)
                    return
                body = f.read(length)
                if opcode == OP_FOOTER:
                    return
                yield offset, opcode, body

    def read_metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records before the first chunk (the logger writes its record first)."""
        from mcap.records import Metadata

        for _, opcode, body in self._records([]):
            if opcode == OP_METADATA:
                try:
                    rec = Metadata.read(_stream(body))
                except Exception:  # a garbled metadata record: treated as absent
                    continue
                self.metadata[rec.name] = dict(rec.metadata)
            elif opcode == OP_CHUNK or opcode == OP_MESSAGE:
                break
        return self.metadata

    def _chunk_records(self, offset: int, body: bytes) -> list | None:
        from mcap.records import Chunk
        from mcap.stream_reader import breakup_chunk

        try:
            return breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
        except Exception as exc:  # zstd/lz4 errors, CRC mismatch, a garbled inner record
            self.damage.append(Damage(offset, f"chunk at byte {offset} unreadable ({type(exc).__name__}: {exc})"))
            return None

    def messages(self) -> Iterator[ScannedMessage]:
        """Every readable message in file order; damaged chunks are skipped and recorded."""
        from mcap.records import Channel, Message, Metadata, Schema

        schemas: dict[int, Schema] = {}
        self.damage = []
        for offset, opcode, body in self._records(self.damage):
            if opcode == OP_DATA_END:
                return
            try:
                if opcode == OP_CHUNK:
                    inner = self._chunk_records(offset, body)
                    if inner is None:
                        continue
                elif opcode == OP_MESSAGE:
                    inner = [Message.read(_stream(body), len(body))]
                elif opcode == OP_SCHEMA:
                    inner = [Schema.read(_stream(body))]
                elif opcode == OP_CHANNEL:
                    inner = [Channel.read(_stream(body))]
                elif opcode == OP_METADATA:
                    rec = Metadata.read(_stream(body))
                    self.metadata[rec.name] = dict(rec.metadata)
                    continue
                else:
                    continue  # indexes, attachments, header: not needed
            except Exception as exc:
                self.damage.append(Damage(offset, f"record at byte {offset} unreadable ({type(exc).__name__})"))
                continue
            for r in inner:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    self.channels[r.id] = (r, schemas.get(r.schema_id))
                elif isinstance(r, Message):
                    entry = self.channels.get(r.channel_id)
                    if entry is None:
                        self.damage.append(Damage(offset, f"message on unknown channel {r.channel_id} at "
                                                          f"t={r.log_time / 1e9:.6f} s (its channel record is lost)"))
                        continue
                    yield self._scanned(entry, r)
        self._read_partial(schemas)

    def _scanned(self, entry: tuple, r) -> ScannedMessage:
        ch, sc = entry
        return ScannedMessage(ch.topic, sc.name if sc else "", sc.encoding if sc else "",
                              sc.data if sc else b"", ch.message_encoding, r.log_time, r.data)

    def _read_partial(self, schemas: dict) -> None:
        """Replace the bytes of a cut-off chunk (``Damage.partial``) by the messages they still hold."""
        if not self.damage or not self.damage[-1].partial or not isinstance(self.damage[-1].partial[0], bytes):
            return
        from mcap.records import Channel, Message, Schema

        cut = self.damage[-1]
        body, cut.partial = cut.partial[0], []
        try:
            records = _partial_chunk_records(body)
        except Exception:  # an unknown compression, a garbled header: nothing to count from
            return
        i = 0
        while i + 9 <= len(records):
            opcode, length = struct.unpack_from("<BQ", records, i)
            if i + 9 + length > len(records):
                break
            rec = bytes(records[i + 9:i + 9 + length])
            i += 9 + length
            try:
                if opcode == OP_SCHEMA:
                    sc = Schema.read(_stream(rec))
                    schemas[sc.id] = sc
                elif opcode == OP_CHANNEL:
                    ch = Channel.read(_stream(rec))
                    self.channels[ch.id] = (ch, schemas.get(ch.schema_id))
                elif opcode == OP_MESSAGE:
                    m = Message.read(_stream(rec), len(rec))
                    if m.channel_id in self.channels:
                        cut.partial.append(self._scanned(self.channels[m.channel_id], m))
            except Exception:
                break

    def topics(self) -> dict[str, str]:
        """``{topic: schema name}`` of every channel (from the summary, else by reading the file; then
        ``damage`` says why the summary was missing)."""
        try:
            from mcap.reader import make_reader

            with open(self.path, "rb") as f:
                summary = make_reader(f).get_summary()
            if summary is not None:
                return {c.topic: (summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "")
                        for c in summary.channels.values()}
        except Exception:  # no readable summary: scan the file
            pass
        for _ in self.messages():
            pass
        return {ch.topic: (sc.name if sc else "") for ch, sc in self.channels.values()}


def _partial_chunk_records(body: bytes) -> bytes:
    """The decompressed records of the first part of a chunk record body (cut off by the file's end)."""
    start, end, size, crc = struct.unpack_from("<QQQI", body, 0)
    (n,) = struct.unpack_from("<I", body, 28)
    compression = body[32:32 + n].decode()
    data = body[32 + n + 8:]  # after the records' length
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")
