"""Stream messages out of ROS 1 and ROS 2 (sqlite3, mcap) bags, raw bytes first.

Offline tools read bags that are far larger than memory, so :class:`BagReader` is a
context manager whose :meth:`BagReader.messages` is a generator over rosbags' own
readers, never a list. Each :class:`BagMessage` exposes the raw serialized bytes, so
event arrays are parsed with numpy (``msg_adapters.EventStreamDecoder.decode_serialized``);
:meth:`BagReader.deserialize` turns any other message into an object with the
typestore from :func:`make_typestore` (event types included), registering types whose
definitions the bag carries.

rosbag2 directories whose ``metadata.yaml`` names an empty or unknown storage plugin
(some recorders leave ``storage_identifier`` blank) are opened file by file: the
storage is inferred from each file's suffix and rosbags' per-file readers are used, so
the bag itself is never modified.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.typesys import Stores, get_types_from_msg

from fe_fusion_vpr_ros.bag.ddd20 import DDD20_SUFFIXES, Ddd20Reader
from fe_fusion_vpr_ros.bag.errors import BagError
from fe_fusion_vpr_ros.bag.msg_types import make_typestore

__all__ = ['STORAGE_SUFFIXES', 'BagMessage', 'BagReader']

#: rosbag2 storage file suffix -> storage plugin name (for directories that omit it).
STORAGE_SUFFIXES: dict[str, str] = {'.db3': 'sqlite3', '.mcap': 'mcap'}
_ROS2_STORAGES = frozenset(STORAGE_SUFFIXES.values())


@dataclass(frozen=True)
class BagMessage:
    """One message as stored: raw bytes plus where and when it was recorded."""

    topic: str
    msgtype: str
    timestamp_ns: int  # log (receive) time
    data: bytes | memoryview
    serialization: str  # 'cdr' (ROS 2) or 'ros1'


def _storage_files(directory: Path) -> list[Path] | None:
    """The storage files of a rosbag2 directory whose metadata names no known plugin.

    Returns None when rosbags can open the directory as it is.
    """
    try:
        metadata = yaml.safe_load((directory / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        msg = f'bag {directory}: metadata.yaml is missing or unreadable ({err})'
        raise BagError(msg) from err
    if metadata.get('storage_identifier') in _ROS2_STORAGES:
        return None
    names = metadata.get('relative_file_paths') or sorted(
        path.name for path in directory.iterdir() if path.suffix in STORAGE_SUFFIXES)
    files = [directory / Path(name).name for name in names]
    unknown = [path.name for path in files if path.suffix not in STORAGE_SUFFIXES]
    missing = [path.name for path in files if not path.is_file()]
    if not files or unknown or missing:
        msg = (
            f'bag {directory}: storage_identifier {metadata.get("storage_identifier")!r} is not one of '
            f'{sorted(_ROS2_STORAGES)} and its storage files cannot be inferred '
            f'(files {names}, missing {missing}, unknown suffixes {unknown}; expected {sorted(STORAGE_SUFFIXES)})'
        )
        raise BagError(msg)
    return files


class BagReader:
    """Read a ``.bag`` file, a rosbag2 directory, a single ``.db3`` / ``.mcap`` file, or a DDD20 ``.hdf5``.

    A DDD20 recording (:mod:`fe_fusion_vpr_ros.bag.ddd20`) reads as a ROS 2 bag of frames,
    libcaer event packets and GPS fixes, so every tool takes it where it takes a bag.

    Use as ``with BagReader(path) as bag: for message in bag.messages(['/events']): ...``.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.exists():
            msg = f'bag {self.path} does not exist'
            raise BagError(msg)
        self.is_ros1 = self.path.is_file() and self.path.suffix == '.bag'
        self.is_ddd20 = self.path.is_file() and self.path.suffix.lower() in DDD20_SUFFIXES
        if self.path.is_file() and not (self.is_ros1 or self.is_ddd20) and self.path.suffix not in STORAGE_SUFFIXES:
            msg = (f'bag {self.path}: unknown file type {self.path.suffix!r}; expected .bag, .db3, .mcap, '
                   f'a directory or a DDD20 recording ({", ".join(DDD20_SUFFIXES)})')
            raise BagError(msg)
        self.serialization = 'ros1' if self.is_ros1 else 'cdr'
        self.typestore = make_typestore(Stores.ROS1_NOETIC if self.is_ros1 else Stores.ROS2_JAZZY)
        self._readers: list[Any] = []
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> BagReader:
        if self.is_ros1:
            sources = [(Ros1Reader, self.path)]
        elif self.is_ddd20:
            sources = [(functools.partial(Ddd20Reader, typestore=self.typestore), self.path)]
        elif self.path.is_dir() and (files := _storage_files(self.path)) is not None:
            sources = [(Ros2Reader, path) for path in files]
        else:
            sources = [(Ros2Reader, self.path)]
        try:
            for reader_type, path in sources:
                self._readers.append(self._stack.enter_context(reader_type(path)))
        except BagError:
            self._stack.close()  # already names the file and what is wrong with it
            self._readers.clear()
            raise
        except Exception as err:  # rosbags raises ReaderError, OSError, KeyError, ... on bad bags
            self._stack.close()
            self._readers.clear()
            msg = f'bag {self.path}: cannot open ({type(err).__name__}: {err})'
            raise BagError(msg) from err
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stack.close()
        self._readers.clear()

    def _require_open(self) -> None:
        if not self._readers:
            msg = f'bag {self.path} is not open; use "with BagReader(path) as bag:"'
            raise BagError(msg)

    @property
    def ddd20(self) -> Ddd20Reader | None:
        """The open DDD20 recording (for its vehicle signals), None for a bag."""
        self._require_open()
        return self._readers[0] if self.is_ddd20 else None

    @property
    def connections(self) -> list[Connection]:
        """rosbags connections of every storage file."""
        self._require_open()
        return [connection for reader in self._readers for connection in reader.connections]

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> message type."""
        return {connection.topic: connection.msgtype for connection in self.connections}

    def message_count(self, topic: str) -> int:
        """Number of messages on ``topic`` (raises BagError naming the topics if absent)."""
        return sum(connection.msgcount for connection in self._connections_for([topic]))

    def _connections_for(self, topics: Iterable[str] | None) -> list[Connection]:
        connections = self.connections
        if topics is None:
            return connections
        wanted = list(topics)
        missing = sorted(set(wanted) - {connection.topic for connection in connections})
        if missing:
            available = ', '.join(f'{name} ({kind})' for name, kind in sorted(self.topics.items()))
            msg = f'bag {self.path}: topic(s) {missing} not found; available: {available or "none"}'
            raise BagError(msg)
        return [connection for connection in connections if connection.topic in wanted]

    def messages(
        self, topics: Iterable[str] | None = None, *, start_ns: int | None = None, stop_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Yield the messages of ``topics`` (all if None) in time order of each storage file."""
        selected = self._connections_for(topics)
        for reader in self._readers:
            own = [connection for connection in reader.connections if connection in selected]
            if not own:
                continue
            for connection, timestamp, data in reader.messages(own, start=start_ns, stop=stop_ns):
                yield BagMessage(connection.topic, connection.msgtype, timestamp, data, self.serialization)

    def deserialize(self, message: BagMessage) -> Any:
        """Deserialize one message to a rosbags message object."""
        self._register(message)
        try:
            if message.serialization == 'ros1':
                return self.typestore.deserialize_ros1(message.data, message.msgtype)
            return self.typestore.deserialize_cdr(message.data, message.msgtype)
        except Exception as err:  # rosbags raises SerdeError, struct.error, IndexError on bad bytes
            msg = f'bag {self.path}: message on {message.topic} is not a valid {message.msgtype} ({err})'
            raise BagError(msg) from err

    def _register(self, message: BagMessage) -> None:
        if message.msgtype in self.typestore.fielddefs:
            return
        for connection in self.connections:
            definition = connection.msgdef
            if connection.msgtype == message.msgtype and definition.format == MessageDefinitionFormat.MSG:
                self.typestore.register(get_types_from_msg(definition.data, message.msgtype))
                return
        msg = f'bag {self.path}: type {message.msgtype} of {message.topic} is unknown and not defined in the bag'
        raise BagError(msg)
