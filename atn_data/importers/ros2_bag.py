"""The checked reading layer of ROS 2 bags: what is a bag (a rosbag2 folder, a ROS 2 MCAP), the
files it reads (each inside the bag folder, sizes checked before rosbags allocates for them),
and a rosbags AnyReader whose every call goes through one guard: whatever rosbags raises on a
damaged file (its own errors, AssertionError, KeyError, struct.error, UnicodeDecodeError,
MemoryError...) becomes one BadFieldError naming the bag, or ChangedSourceError when a file
changed meanwhile."""

from __future__ import annotations

import os
import struct
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePath

from atn_data.errors import AtnDataError, BadFieldError, BadInputError, UnsafePathError
from atn_data.importers import rosbags_mcap
from atn_data.importers.common import SourceWatch, hash_file, open_source, read_source
from atn_data.layout import HASH_ALGORITHM
from atn_data.ros2_detect import (
    BAG_KEY,
    MCAP_MAGIC,
    METADATA,
    bag_root,
    is_bag_folder,
    is_ros2_mcap,
    mcap_profile,
    printable,
    safe_text,
)

__all__ = ["bag_root", "is_bag_folder", "is_ros2_mcap", "mcap_profile", "printable", "safe_text"]

MAX_METADATA_BYTES = 16 * 1024 * 1024
# The most one MCAP chunk may hold decompressed (rosbag2 writes chunks of a few MB): rosbags
# allocates what a chunk declares, so a declaration past this is refused before it reads.
MAX_CHUNK_BYTES = 1024 * 1024 * 1024
_CHUNK, _CHUNK_INDEX, _FOOTER = 0x06, 0x08, 0x02


# -- the bag's files ----------------------------------------------------------------------------


def read_metadata(folder: Path) -> dict:
    """`metadata.yaml`'s `rosbag2_bagfile_information`, or one BadFieldError naming it."""
    from ruamel.yaml import YAML

    meta = folder / METADATA
    try:
        text = read_source(meta, folder, MAX_METADATA_BYTES).decode("utf-8")
        doc = YAML(typ="safe").load(text)
        info = doc[BAG_KEY]
        if not isinstance(info, dict):
            raise TypeError(f"{BAG_KEY} is no mapping")
        return info
    except UnsafePathError:
        raise
    except FileNotFoundError as exc:
        raise BadInputError(meta, "not found") from exc
    except Exception as exc:  # YAML errors, a missing key, text that is not UTF-8
        raise BadFieldError(meta, f"not a rosbag2 metadata file ({_short(exc)})") from exc


def storage_files(bag: Path) -> list[Path]:
    """Every file the import reads, metadata first: each a regular file inside the bag folder
    (a link out of it is refused), in the order `metadata.yaml` lists them."""
    if not bag.is_dir():
        _check_file(bag, None)
        return [bag]
    info = read_metadata(bag)
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise BadFieldError(bag / METADATA, "relative_file_paths lists no storage files")
    files = [bag / METADATA, *(bag / PurePath(n).name for n in names)]
    for f in files[1:]:
        _check_file(f, bag)
    return files


def _check_file(path: Path, root: Path | None) -> None:
    try:
        os.close(open_source(path, root))
    except FileNotFoundError as exc:
        raise BadInputError(path, "storage file of the bag not found") from exc
    except PermissionError as exc:
        raise BadInputError(path, "cannot be read (permission denied)") from exc
    except RuntimeError as exc:  # pathlib's word for a symlink loop
        raise UnsafePathError(path, "a symlink loop") from exc


def source_entries(bag: Path, files: list[Path]) -> list[dict[str, object]]:
    """Provenance entries of the bag's files: names from the bag folder down (never the
    machine's folders above it), always UTF-8, each with its size and digest."""
    out = []
    for f in files:
        name = f"{bag.name}/{f.name}" if bag.is_dir() else f.name
        out.append(
            {"name": safe_text(name), "size": f.stat().st_size, HASH_ALGORITHM: hash_file(f)}
        )
    return out


# -- the checked reading layer ------------------------------------------------------------------


def _short(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


class CheckedBag:
    """A rosbags AnyReader whose every read goes through `guard`: what rosbags raises becomes
    one BadFieldError naming the bag, or ChangedSourceError when a file changed meanwhile."""

    def __init__(self, bag: Path, files: list[Path], reader, watch: SourceWatch) -> None:
        self.bag, self.files, self.reader, self.watch = bag, files, reader, watch
        with self.guard("cannot list its topics"):
            self.types: dict[str, str] = {}
            self.all_types: dict[str, set[str]] = {}
            self.counts: Counter = Counter()
            for c in reader.connections:
                self.types.setdefault(c.topic, c.msgtype)
                self.all_types.setdefault(c.topic, set()).add(c.msgtype)
                self.counts[c.topic] += int(c.msgcount)
            self.fielddefs = reader.typestore.fielddefs

    @contextmanager
    def guard(self, what: str) -> Iterator[None]:
        try:
            yield
        except AtnDataError:
            raise
        except Exception as exc:  # noqa: BLE001 - each is the bag's fault, said in one line
            raise self.failure(what, exc) from exc

    def failure(self, what: str, exc: Exception) -> AtnDataError:
        """What `guard` raises for `exc`: ChangedSourceError when a file changed, else one
        BadFieldError naming the bag (the per-message paths raise it without a `with`)."""
        self.watch.check()
        return BadFieldError(self.bag, printable(f"{what} ({_short(exc)})"))

    def check_one_type(self, topics: set[str]) -> None:
        """Each of `topics` carries one message type (a role reads the fields of one)."""
        for topic in sorted(topics):
            if len(kinds := self.all_types.get(topic, ())) > 1:
                raise BadFieldError(
                    self.bag,
                    printable(
                        f"{topic} carries messages of {len(kinds)} types "
                        f"({', '.join(sorted(kinds))}): a role's topic must carry one"
                    ),
                )

    def connections(self, topics: set[str]) -> list:
        """The bag's connections of `topics`, in the bag's order."""
        with self.guard("damaged ROS 2 bag"):
            return [c for c in self.reader.connections if c.topic in topics]

    def messages(self, conns: list) -> Iterator[tuple[object, int, bytes]]:
        """(connection, log time, raw message) of the connections `conns` (`connections`), in
        log-time order; a log time that is no integer of nanoseconds since the epoch (a
        damaged storage) is refused."""
        with self.guard("damaged ROS 2 bag"):
            it = self._messages(conns) if conns else iter(())
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except AtnDataError:
                raise
            except Exception as exc:  # noqa: BLE001 - as `guard`, without a `with` a message
                raise self.failure("damaged ROS 2 bag", exc) from exc
            log_ns = item[1]
            if isinstance(log_ns, bool) or not isinstance(log_ns, int) or not 0 <= log_ns < 2**63:
                shown = printable(repr(log_ns), 40)
                raise BadFieldError(
                    self.bag,
                    f"{printable(item[0].topic)} message of log time {shown}: "
                    "not nanoseconds since the epoch (a damaged storage file)",
                )
            yield item

    def _messages(self, conns: list) -> Iterator[tuple[object, int, bytes]]:
        """AnyReader's messages of `conns`; of a bag's one reader, that reader's own (AnyReader
        merges its readers' by time: of one, the same messages, one generator further down)."""
        readers = getattr(self.reader, "readers", None)
        if isinstance(readers, list) and len(readers) == 1:
            return readers[0].messages(connections=conns)
        return self.reader.messages(connections=conns)

    def decode(self, conn, log_ns: int, raw: bytes) -> object:
        try:
            return self.reader.deserialize(raw, conn.msgtype)
        except AtnDataError:
            raise
        except Exception as exc:  # noqa: BLE001 - as `guard`, without a `with` a message
            what = f"{conn.topic} message at {log_ns} ns does not decode as {conn.msgtype}"
            raise self.failure(what, exc) from exc


def check_mcap_sizes(path: Path) -> None:
    """Every top-level record of an MCAP file, its chunks and chunk indexes declare sizes that
    fit the file (and a chunk at most `MAX_CHUNK_BYTES` decompressed), read from the record
    headers alone; BadFieldError naming the file and the byte of the first that does not."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        pos = len(MCAP_MAGIC)
        end = size - len(MCAP_MAGIC)
        while pos < end:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                raise BadFieldError(path, f"MCAP record at byte {pos} cut short")
            op, length = head[0], int.from_bytes(head[1:], "little")
            if length > end - pos - 9:
                raise BadFieldError(
                    path, f"MCAP record at byte {pos} declares {length} bytes, past the file's end"
                )
            if op == _CHUNK:
                _check_chunk(path, f.read(min(length, 28)), pos)
            elif op == _CHUNK_INDEX:
                _check_chunk_index(path, f, length, pos, size)
            elif op == _FOOTER:
                return
            pos += 9 + length


def _check_chunk(path: Path, body: bytes, pos: int) -> None:
    if len(body) >= 24:
        uncompressed = int.from_bytes(body[16:24], "little")
        if uncompressed > MAX_CHUNK_BYTES:
            raise BadFieldError(
                path, f"MCAP chunk at byte {pos} declares {uncompressed} bytes decompressed"
            )


def _check_chunk_index(path: Path, f, length: int, pos: int, size: int) -> None:
    body = f.read(min(length, 4096))
    try:
        start, chunk_length = struct.unpack_from("<QQ", body, 16)
        (map_len,) = struct.unpack_from("<I", body, 32)
        at = 36 + map_len + 8
        (name_len,) = struct.unpack_from("<I", body, at)
        compressed, uncompressed = struct.unpack_from("<QQ", body, at + 4 + name_len)
    except struct.error as exc:
        raise BadFieldError(path, f"MCAP chunk index at byte {pos} cut short") from exc
    if start + chunk_length > size or compressed > chunk_length or uncompressed > MAX_CHUNK_BYTES:
        raise BadFieldError(
            path,
            f"MCAP chunk index at byte {pos} declares a chunk of {compressed} bytes "
            f"({uncompressed} decompressed) at byte {start}, past what the file holds",
        )


@dataclass(frozen=True)
class PlainConnection:
    """A channel of an MCAP file of no ROS 2 profile, as AnyReader's connections read."""

    id: int
    topic: str
    msgtype: str
    msgcount: int


class PlainMcapReader:
    """An MCAP file with ROS 2 schemas (`ros2msg`, `ros2idl`) but another profile, which
    rosbags refuses: read with the mcap library, decoded with a type store of its schemas."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = None
        self.connections: list[PlainConnection] = []

    def open(self) -> None:
        from mcap.reader import make_reader
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        self._reader = make_reader(self._file)
        summary = self._reader.get_summary()
        if summary is None:
            raise ValueError("no summary section (an unindexed MCAP)")
        types: dict = {}
        for schema in summary.schemas.values():
            text = schema.data.decode("utf-8")
            if schema.encoding == "ros2msg":
                types.update(get_types_from_msg(text, schema.name))
            elif schema.encoding == "ros2idl":
                types.update(_idl_types(text, get_types_from_idl))
            else:
                raise ValueError(f"schema {schema.name} is {schema.encoding!r}, not ROS 2")
        self.typestore = get_typestore(Stores.EMPTY)
        self.typestore.register(types)
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, ch in sorted(summary.channels.items()):
            if ch.message_encoding != "cdr":
                raise ValueError(f"channel {ch.topic} is {ch.message_encoding!r}, not CDR")
            name = summary.schemas[ch.schema_id].name
            self.connections.append(PlainConnection(cid, ch.topic, name, counts.get(cid, 0)))

    def messages(self, connections) -> Iterator[tuple[PlainConnection, int, bytes]]:
        by_id = {c.id: c for c in connections}
        topics = sorted({c.topic for c in connections})
        for _, channel, message in self._reader.iter_messages(topics=topics):
            if channel.id in by_id:
                yield by_id[channel.id], message.log_time, message.data

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


def _idl_types(text: str, parse) -> dict:
    """The types of a `ros2idl` schema: one IDL, or several, each after a line of 80 `=` and
    `IDL: pkg/msg/Name`, as rosbag2 writes a type with its dependencies."""
    sep = "=" * 80 + "\n"
    if not text.startswith(f"{sep}IDL: "):
        return parse(text)
    out: dict = {}
    for part in text.split(sep)[1:]:
        out.update(parse(part.split("\n", 1)[1]))
    return out


@contextmanager
def open_bag(bag: Path) -> Iterator[CheckedBag]:
    """The bag, its files checked first (no link out of its folder, no FIFO)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    rosbags_mcap.install()
    files = storage_files(bag)
    watch = SourceWatch(files)
    for f in files:
        if f.suffix.lower() == ".mcap":
            check_mcap_sizes(f)
    try:
        if bag.is_file() and mcap_profile(bag) != "ros2":  # rosbags reads only that profile
            reader = PlainMcapReader(bag)
        else:
            # Humble's types for bags that carry no definitions (SQLite bags before Iron).
            reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags' errors, and those of a damaged file
        watch.check()
        raise BadFieldError(bag, printable(f"not a readable ROS 2 bag ({_short(exc)})")) from exc
    try:
        yield CheckedBag(bag, files, reader, watch)
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a reader that failed mid-read
            pass
