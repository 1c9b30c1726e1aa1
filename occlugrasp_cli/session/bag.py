"""rosbag2 recordings in MCAP storage: locate the files, list topics, stream raw messages.

A recording is a folder with ``metadata.yaml`` and ``*.mcap`` files, or a bare ``.mcap``. Files
with an intact summary are read through their chunk indexes; a file cut short (a crashed
recorder, a partial copy) is read record by record up to the cut, and the loss is reported in
:attr:`Bag.truncation` rather than raised.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple, cast

import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Chunk, ChunkIndex, Message
from mcap.stream_reader import CRCValidationError, breakup_chunk

from ..errors import SessionError
from . import cdr
from .folder import expected_counts, session_files

__all__ = [
    "Bag",
    "Channel",
    "RawMessage",
    "SchemaDef",
    "TopicInfo",
    "Truncation",
    "open_bag",
    "session_files",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 256 << 20  # a chunk claiming more is damaged (rosbag2 writes ~1-4 MiB chunks)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording: ``name``, message ``type``, message ``count``, channel ``metadata``."""

    name: str
    type: str
    count: int
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Truncation:
    """What was lost from a file that ends inside a record.

    ``bytes_read`` of ``file_size`` bytes were intact; ``messages_read`` messages were recovered
    and ``messages_expected`` is what ``metadata.yaml`` lists for the file (None without it).
    """

    file: Path
    bytes_read: int
    file_size: int
    messages_read: int
    messages_expected: int | None

    def describe(self) -> str:
        lost = (
            f"{self.messages_expected - self.messages_read} of {self.messages_expected} messages lost"
            if self.messages_expected is not None
            else f"{self.file_size - self.bytes_read} bytes after the cut lost"
        )
        return (
            f"{self.file.name} is truncated: intact up to byte {self.bytes_read} of {self.file_size}; "
            f"read {self.messages_read} messages, {lost}"
        )


class SchemaDef(NamedTuple):
    """A message definition stored in an MCAP file: the type ``name`` and its ``ros2msg`` ``text``."""

    name: str
    text: str


class Channel(NamedTuple):
    """An MCAP channel: its ``topic``, the id of its schema in its file, its ``metadata`` (QoS...)."""

    topic: str
    schema_id: int
    metadata: dict[str, str]


class RawMessage(NamedTuple):
    """A message as stored: ``topic``, ``log_time_ns``, CDR ``data``, the ``type`` name, and which
    (file, schema) definition decodes it."""

    topic: str
    type: str
    log_time_ns: int
    data: bytes
    schema_key: tuple[int, int]


class _Capped:
    """A file whose reads never ask for more than what is left of it.

    A damaged length field (a chunk's data length, a record's) would make the mcap library ask
    ``read(2**60)``, which allocates the buffer before it reads: a MemoryError, or the machine's
    memory. Capped, the read comes back short and the record is found truncated or damaged.
    """

    def __init__(self, f: Any, size: int) -> None:
        self._f, self._size = f, size

    def read(self, n: int = -1) -> bytes:
        left = max(0, self._size - self._f.tell())
        return self._f.read(left if n is None or n < 0 else min(n, left))

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True


def _reader_file(f: _Capped) -> IO[bytes]:
    # The mcap readers call only read, seek and tell, which _Capped has.
    return cast(IO[bytes], f)


class _File:
    """One MCAP file: its channels, schemas, counts, and whether its summary is usable."""

    def __init__(self, path: Path, expected: int | None) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.truncation: Truncation | None = None
        self.schemas: dict[int, SchemaDef] = {}  # by schema id
        self.channels: dict[int, Channel] = {}  # by channel id
        self.counts: dict[int, int] = {}
        with path.open("rb") as raw_f:
            f = _Capped(raw_f, self.size)
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise SessionError(
                    f"{path} is not an MCAP file (it lacks the MCAP magic bytes); "
                    "give a rosbag2 folder with MCAP storage or a .mcap file"
                )
            f.seek(0)
            summary = None
            try:
                summary = SeekingReader(_reader_file(f)).get_summary()
            except Exception:  # any garbled footer or summary record: scan the file instead
                summary = None
            self.damaged: dict[int, str] = {}  # chunk offset -> why it was skipped
            self.chunk_indexes: list[ChunkIndex] = []
            if summary is not None and summary.statistics is not None and summary.chunk_indexes:
                self.indexed = True
                self.chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
                for sid, s in summary.schemas.items():
                    self.schemas[sid] = SchemaDef(s.name, s.data.decode(errors="replace"))
                for cid, c in summary.channels.items():
                    self.channels[cid] = Channel(c.topic, c.schema_id, dict(c.metadata))
                self.counts = dict(summary.statistics.channel_message_counts)
                return
        # No usable summary: scan the file once to learn channels and counts, and where it ends.
        self.indexed = False
        for _ in self._scan(None):
            pass
        if self.truncation is not None:
            self.truncation = Truncation(
                path, self.truncation.bytes_read, self.size, sum(self.counts.values()), expected
            )

    def _scan(self, channel_ids: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        counts: dict[int, int] = {}
        with self.path.open("rb") as raw_f:
            f = _Capped(raw_f, self.size)
            reader = NonSeekingReader(_reader_file(f), record_size_limit=self.size + 1, validate_crcs=True)
            it = reader.iter_messages(log_time_order=False)
            intact = len(MCAP_MAGIC)
            while True:
                try:
                    schema, channel, message = next(it)
                except StopIteration:
                    break
                except CRCValidationError:
                    # Damaged bytes (the CRC of a chunk or of the data section does not match):
                    # what was read before them is intact; reading stops there.
                    self.damaged.setdefault(intact, "a CRC does not match (damaged bytes)")
                    break
                except MemoryError:
                    raise
                except Exception:
                    # The file ends inside a record (or a record is garbled, or a chunk does not
                    # decompress): what was read before it is intact.
                    self.truncation = Truncation(self.path, intact, self.size, 0, None)
                    break
                intact = f.tell()
                if channel.id not in self.channels:
                    self.channels[channel.id] = Channel(
                        channel.topic, channel.schema_id, dict(channel.metadata)
                    )
                    if schema is not None:
                        self.schemas[schema.id] = SchemaDef(schema.name, schema.data.decode(errors="replace"))
                counts[channel.id] = counts.get(channel.id, 0) + 1
                if channel_ids is None or channel.id in channel_ids:
                    yield channel.id, message.log_time, message.data
        if channel_ids is None:
            self.counts = counts

    def iter_raw(self, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
        if not self.indexed:
            yield from self._scan(channel_ids)
            return
        # Chunk by chunk (not the library's iter_messages) so that a damaged chunk — a CRC that
        # does not match, a zstd frame that does not decompress — is skipped and reported while
        # the intact chunks around it are read, as for a truncated file.
        with self.path.open("rb") as raw_f:
            f = _Capped(raw_f, self.size)
            for ci in self.chunk_indexes:
                ids = set(ci.message_index_offsets)
                if ids and not ids & channel_ids:
                    continue
                records = self._chunk_records(f, ci)
                for record in records:
                    if isinstance(record, Message) and record.channel_id in channel_ids:
                        yield record.channel_id, record.log_time, record.data

    def _chunk_records(self, f: Any, ci: ChunkIndex) -> list[Any]:
        """The records of one chunk, or [] (and the chunk in :attr:`damaged`) when it is damaged."""
        try:
            if ci.uncompressed_size > MAX_CHUNK_BYTES:
                raise ValueError(f"it claims {ci.uncompressed_size} bytes uncompressed")
            f.seek(ci.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(f))
            if chunk.uncompressed_size > MAX_CHUNK_BYTES:
                raise ValueError(f"it claims {chunk.uncompressed_size} bytes uncompressed")
            return breakup_chunk(chunk, validate_crc=True)
        except CRCValidationError:
            why = "its CRC does not match (damaged bytes)"
        except MemoryError:
            raise
        except Exception as err:  # zstd/lz4 errors, short reads, bad lengths: all mean damage here
            why = f"it does not decode ({type(err).__name__}: {' '.join(str(err).split())[:80]})"
        if ci.chunk_start_offset not in self.damaged:
            self.damaged[ci.chunk_start_offset] = why
        return []

    def type_name(self, schema_id: int) -> str:
        """The message type a schema id names, "" for a channel without a (known) schema."""
        schema = self.schemas.get(schema_id)
        return schema.name if schema is not None else ""

    def describe_damage(self) -> str | None:
        """One line on the damaged chunks met so far, or None."""
        if not self.damaged:
            return None
        first = min(self.damaged)
        if not self.indexed:  # read record by record: reading stopped at the damage
            return f"{self.path.name} is damaged at byte {first}: {self.damaged[first]}; what follows is not read"
        return (
            f"{self.path.name}: {len(self.damaged)} of {len(self.chunk_indexes)} chunks are damaged and "
            f"skipped (first at byte {first}: {self.damaged[first]}); the intact chunks are read"
        )


class Bag:
    """A rosbag2 recording opened for reading.

    ``topics`` maps topic name → :class:`TopicInfo` (counts over all files); ``truncation`` lists
    the files that end inside a record, with what was lost.
    """

    def __init__(self, path: Path, files: list[Path], metadata: dict[str, Any] | None) -> None:
        self.path = path
        self.metadata = metadata
        expected = expected_counts(metadata)
        self._files = [_File(p, expected.get(p.name)) for p in files]
        self.files = files
        self.truncation = [f.truncation for f in self._files if f.truncation is not None]
        self.warnings: list[str] = []  # about the folder itself (files listed twice, ...)
        topics: dict[str, TopicInfo] = {}
        for f in self._files:
            for cid, ch in f.channels.items():
                old = topics.get(ch.topic)
                count = f.counts.get(cid, 0) + (old.count if old else 0)
                meta = ch.metadata if old is None else old.metadata
                topics[ch.topic] = TopicInfo(ch.topic, f.type_name(ch.schema_id), count, meta)
        # metadata.yaml may name QoS profiles the MCAP channels lack (older recorders).
        for entry in (metadata or {}).get("topics_with_message_count", []) or []:
            tm = entry.get("topic_metadata", {}) if isinstance(entry, dict) else {}
            if not isinstance(tm, dict):
                continue
            name = tm.get("name")
            if name in topics and "offered_qos_profiles" not in topics[name].metadata:
                qos = tm.get("offered_qos_profiles")
                if qos:
                    meta = dict(topics[name].metadata, offered_qos_profiles=_yaml_text(qos))
                    t = topics[name]
                    topics[name] = TopicInfo(t.name, t.type, t.count, meta)
        self.topics = dict(sorted(topics.items()))
        self._decoders: dict[tuple[int, int], cdr.Decoder] = {}

    def damage(self) -> list[str]:
        """One line per file with damaged chunks met so far (reading skips them)."""
        return [d for f in self._files if (d := f.describe_damage()) is not None]

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def topics_of_type(self, *types: str) -> list[str]:
        return [t.name for t in self.topics.values() if t.type in types]

    def raw(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        """Raw messages of the given topics, file by file, in storage order (not sorted by time)."""
        wanted = set(topics)
        for fi, f in enumerate(self._files):
            ids = {cid for cid, ch in f.channels.items() if ch.topic in wanted}
            if not ids:
                continue
            for cid, log_time, data in f.iter_raw(ids):
                ch = f.channels[cid]
                yield RawMessage(ch.topic, f.type_name(ch.schema_id), log_time, data, (fi, ch.schema_id))

    def decode(self, raw: RawMessage) -> Any:
        """Decode a raw message with the definition the recording carries for its type."""
        return self._decoder(raw.schema_key)(raw.data)

    def _decoder(self, key: tuple[int, int]) -> cdr.Decoder:
        dec = self._decoders.get(key)
        if dec is None:
            file, schema_id = self._files[key[0]], key[1]
            schema = file.schemas.get(schema_id)
            if schema is None:
                raise SessionError(f"{file.path} has a channel without a message definition")
            try:
                dec = cdr.decoder(schema.name, schema.text)
            except Exception as err:  # the recording's own schema text is malformed
                raise SessionError(f"can't parse the message definition of {schema.name}: {err}") from err
            self._decoders[key] = dec
        return dec

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[RawMessage, Any]]:
        """(raw, decoded) pairs for the given topics."""
        for raw in self.raw(topics):
            try:
                msg = self.decode(raw)
            except SessionError:
                raise
            except Exception as err:
                raise SessionError(f"a {raw.type} message on {raw.topic} does not decode: {err}") from err
            yield raw, msg


def _yaml_text(value: Any) -> str:
    return value if isinstance(value, str) else yaml.safe_dump(value, sort_keys=False)


def open_bag(path: str | Path) -> Bag:
    """Open a rosbag2 folder (``metadata.yaml`` + ``*.mcap``) or a bare ``.mcap`` file."""
    path = Path(path)
    files, metadata, warnings = session_files(path)
    bag = Bag(path, files, metadata)
    bag.warnings.extend(warnings)
    return bag
