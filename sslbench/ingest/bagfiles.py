"""A ROS 2 bag as one stream of messages: one MCAP file, a directory of split files, or a SQLite bag.

``ros2 bag record`` writes a directory: ``metadata.yaml`` and one or more storage files, split by
size or duration (``rosbag2_0.mcap``, ``rosbag2_1.mcap``, ...). :func:`open_bag` reads such a
directory as one bag, its files in the order ``metadata.yaml`` lists them (``relative_file_paths``),
or, without it, in natural order (``_2`` before ``_10``): transforms on ``/tf_static`` written only to
the first file, and episodes that run across a split, read as in one file.

MCAP files are read with :class:`~sslbench.ingest.mcapscan.McapScan` (damage-tolerant, no summary
needed). SQLite bags (``.db3``, the rosbag2 default before Jazzy) are read with the ``rosbags``
library (``pip install 'sslbench[rosbags]'``), whose type store decodes their CDR messages; without
it the error names the conversion to MCAP.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Iterator

from sslbench.errors import UserError
from sslbench.ingest.mcapscan import Damage, McapScan, ScannedMessage

#: What to run when ``rosbags`` is missing: rosbag2's own conversion of a SQLite bag to MCAP.
CONVERT_HINT = ("install the reader with pip install 'sslbench[rosbags]', or convert the bag to MCAP: "
                "ros2 bag convert -i BAG -o out.yaml, with out.yaml holding "
                "'output_bags: [{uri: BAG_mcap, storage_id: mcap}]'")
#: rosbags' type store for the decoded messages (sensor_msgs, std_msgs, tf2_msgs are the same in every distro).
TYPESTORE = "ROS2_HUMBLE"


def natural_key(path: Path) -> list:
    """Sort key of a file name with its digit runs compared as numbers (``bag_2`` before ``bag_10``)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def bag_files(path) -> tuple[list[Path], str]:
    """The storage files of a bag and their storage (``"mcap"`` or ``"sqlite3"``), in bag order."""
    path = Path(path)
    if path.is_file():
        return [path], "sqlite3" if path.suffix == ".db3" else "mcap"
    if not path.is_dir():
        raise UserError(f"{path}: no such bag (file or directory)")
    meta = path / "metadata.yaml"
    if meta.is_file():
        import yaml

        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information") or {}
            names = [str(n) for n in info.get("relative_file_paths") or []]
        except (yaml.YAMLError, AttributeError, TypeError, UnicodeDecodeError) as exc:
            raise UserError(f"{meta}: not a rosbag2 metadata file ({type(exc).__name__})") from None
        storage = str(info.get("storage_identifier") or "")
        if names:
            files = [path / n for n in names]
            missing = [f.name for f in files if not f.is_file()]
            if missing:
                raise UserError(f"{meta}: lists {', '.join(missing)}, which the directory lacks")
            if str(info.get("compression_mode") or "").upper() == "FILE" and storage != "sqlite3":
                raise UserError(f"{meta}: file-compressed MCAP bags are not supported; record with "
                                "--compression-mode message or none")
            return files, storage or ("sqlite3" if files[0].suffix == ".db3" else "mcap")
    for suffix, storage in ((".mcap", "mcap"), (".db3", "sqlite3")):
        files = sorted(path.glob(f"*{suffix}"), key=natural_key)
        if files:
            return files, storage
    raise UserError(f"{path}: directory holds no bag files (*.mcap, *.db3)")


def bag_sha256(path) -> str:
    """SHA-256 of a bag: of the file, or of a directory's storage files (names and contents) in order."""
    path = Path(path)
    files = [path] if path.is_file() else bag_files(path)[0]
    h = hashlib.sha256()
    for f in files:
        if not path.is_file():
            h.update(f.name.encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 22), b""):
                h.update(block)
    return h.hexdigest()


class SplitScan:
    """Several MCAP files read one after the other with the interface of :class:`McapScan`.

    ``damage`` names the file each entry is in; channel and schema ids are per file, as MCAP has them.
    """

    def __init__(self, path, files: list[Path]):
        self.path = Path(path)
        self.scans = [McapScan(f) for f in files]
        self.damage: list[Damage] = []

    @property
    def lost_data(self) -> list[Damage]:
        return [d for d in self.damage if d.lost]

    def messages(self) -> Iterator[ScannedMessage]:
        self.damage = []
        for scan in self.scans:
            seen = 0
            for msg in scan.messages():
                for d in scan.damage[seen:]:  # damage found before this message, in this file
                    self.damage.append(_named(d, scan.path))
                seen = len(scan.damage)
                yield msg
            for d in scan.damage[seen:]:
                self.damage.append(_named(d, scan.path))

    def topics(self) -> dict[str, str]:
        found: dict[str, str] = {}
        for scan in self.scans:
            for topic, schema in scan.topics().items():
                found.setdefault(topic, schema)
        self.damage = [_named(d, s.path) for s in self.scans for d in s.damage]
        return found


def _named(d: Damage, path: Path) -> Damage:
    return Damage(d.offset, f"{path.name}: {d.reason}", d.lost, list(d.partial))


class Db3Scan:
    """A SQLite (``.db3``) bag read with ``rosbags``; messages carry their decoder (``decode``)."""

    def __init__(self, path, files: list[Path]):
        self.path = Path(path)
        self.damage: list[Damage] = []
        try:
            from rosbags.rosbag2 import Reader
            from rosbags.typesys import Stores, get_typestore
        except ImportError:
            raise UserError(f"{self.path}: a ROS 2 SQLite bag (.db3) needs the rosbags library: {CONVERT_HINT}") from None
        self._reader_cls = Reader
        self._store = get_typestore(getattr(Stores, TYPESTORE))
        # a directory with metadata.yaml is read as rosbag2 lays it out; a bare .db3 file alone
        self._targets = [self.path] if (self.path.is_dir() and (self.path / "metadata.yaml").is_file()) else files

    @property
    def lost_data(self) -> list[Damage]:
        return [d for d in self.damage if d.lost]

    def _open(self, target: Path):
        try:
            reader = self._reader_cls(target)
            reader.open()
        except Exception as exc:  # rosbags' ReaderError, sqlite errors on a damaged file, ...
            raise UserError(f"{target}: cannot read the SQLite bag ({type(exc).__name__}: {exc})") from None
        return reader

    def messages(self) -> Iterator[ScannedMessage]:
        self.damage = []
        for target in self._targets:
            reader = self._open(target)
            try:
                for conn, stamp, raw in reader.messages():
                    yield ScannedMessage(conn.topic, conn.msgtype, "ros2msg", b"", "cdr", int(stamp), bytes(raw),
                                         decode=self._decoder(conn.msgtype))
            except UserError:
                raise
            except Exception as exc:
                self.damage.append(Damage(0, f"{target.name}: reading stopped ({type(exc).__name__}: {exc})"))
            finally:
                reader.close()

    def _decoder(self, msgtype: str):
        store = self._store

        def decode(data: bytes):
            return store.deserialize_cdr(data, msgtype)
        return decode

    def topics(self) -> dict[str, str]:
        found: dict[str, str] = {}
        for target in self._targets:
            reader = self._open(target)
            try:
                for conn in reader.connections:
                    found.setdefault(conn.topic, conn.msgtype)
            finally:
                reader.close()
        return found


def open_bag(path):
    """The message scan of a bag path (see the module docstring)."""
    files, storage = bag_files(path)
    if storage == "sqlite3":
        return Db3Scan(path, files)
    if storage != "mcap":
        raise UserError(f"{path}: bag storage {storage!r} is not supported (mcap or sqlite3)")
    if len(files) == 1 and Path(path).is_file():
        return McapScan(files[0])
    return SplitScan(path, files)
