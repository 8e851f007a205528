"""Sequential, damage-tolerant reading of an MCAP file (complete, truncated or partly corrupt).

The file is read front to back without its summary, so a log whose writer was killed (no summary, a
cut-off last chunk) still yields every message before the damage. A chunk that fails to decompress or
fails its CRC is skipped and reported; reading resumes at the next record. A cut-off or garbled record
frame ends the scan and is reported as the damage at that byte offset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from sslbench.errors import UserError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Damage:
    """Where and why reading stopped or skipped data."""

    offset: int
    reason: str


@dataclass
class ScannedMessage:
    """One message with its channel topic, schema name/encoding and the message record."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    log_time: int
    data: bytes


@dataclass
class McapScan:
    """Iterate the messages of ``path``; after iterating, ``metadata`` and ``damage`` are filled."""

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
            raise UserError(f"{self.path}: not an MCAP file (bad magic bytes)")

    def read_metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records, reading only up to the first chunk (the logger writes them first)."""
        from mcap.records import Chunk, Metadata

        for rec in self._records(stop_at_chunk=True):
            if isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Chunk):
                break
        return self.metadata

    def _records(self, stop_at_chunk: bool = False) -> Iterator:
        from mcap.exceptions import McapError
        from mcap.stream_reader import StreamReader

        with open(self.path, "rb") as f:
            reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 32)
            try:
                for rec in reader.records:
                    yield rec
            except (McapError, ValueError, OSError, UnicodeDecodeError, MemoryError) as exc:
                if not stop_at_chunk:
                    why = "file ends mid-record (truncated)" if type(exc).__name__ == "EndOfFile" else str(exc)
                    self.damage.append(Damage(f.tell(), why or type(exc).__name__))

    def messages(self) -> Iterator[ScannedMessage]:
        """Every readable message in file order; damaged chunks are skipped and recorded."""
        from mcap.records import Channel, Chunk, DataEnd, Message, Metadata, Schema
        from mcap.stream_reader import breakup_chunk

        schemas: dict[int, Schema] = {}
        self.damage = []
        offset = 0
        for rec in self._records():
            if isinstance(rec, DataEnd):
                return
            if isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
                continue
            if isinstance(rec, Chunk):
                offset += 1
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:  # zstd/lz4 errors, CRC mismatch, a garbled inner record
                    self.damage.append(Damage(-1, f"chunk {offset} (t={rec.message_start_time / 1e9:.6f} s) "
                                                  f"unreadable: {type(exc).__name__}: {exc}"))
                    continue
            else:
                inner = [rec]
            for r in inner:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    self.channels[r.id] = (r, schemas.get(r.schema_id))
                elif isinstance(r, Message):
                    entry = self.channels.get(r.channel_id)
                    if entry is None:
                        self.damage.append(Damage(-1, f"message on unknown channel {r.channel_id} "
                                                      f"at t={r.log_time / 1e9:.6f} s (its channel record is lost)"))
                        continue
                    ch, sc = entry
                    yield ScannedMessage(ch.topic, sc.name if sc else "", sc.encoding if sc else "",
                                         sc.data if sc else b"", ch.message_encoding, r.log_time, r.data)

    def topics(self) -> dict[str, str]:
        """``{topic: schema name}`` of every channel, reading the whole file (for error messages)."""
        for _ in self.messages():
            pass
        return {ch.topic: (sc.name if sc else "") for ch, sc in self.channels.values()}
