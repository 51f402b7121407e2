"""The place table: one SQLite row per place, keyed by the FAISS row number.

Metadata lives in SQLite so that offline tools (and people with ``sqlite3``) can query a
map by bag, sequence, time or position without loading the index. While a database is
open the table is an in-memory SQLite copy: the directory on disk is never modified in
place, so an interrupted process cannot leave the table out of step with the index; a
save writes a fresh file with SQLite's online backup. Unknown values are NULL.
"""

from __future__ import annotations

import math
import os
import sqlite3
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.database.errors import CorruptDatabaseError, DatabaseError
from msg_adapters import MAX_STAMP_NS

__all__ = ['Place', 'PlaceTable', 'SCHEMA_VERSION']

SCHEMA_VERSION = 1
_COLUMNS = ('id', 'stamp_ns', 'source_bag', 'topic', 'sequence', 'x', 'y', 'z',
            'qx', 'qy', 'qz', 'qw', 'latitude', 'longitude', 'altitude')
_SCHEMA = """
CREATE TABLE places (
    id INTEGER PRIMARY KEY,      -- FAISS row number, 0..n-1
    stamp_ns INTEGER NOT NULL,   -- image stamp, nanoseconds
    source_bag TEXT,
    topic TEXT,
    sequence TEXT,               -- traverse name, e.g. 'sunset'
    x REAL, y REAL, z REAL,      -- position in a local metric frame, metres
    qx REAL, qy REAL, qz REAL, qw REAL,  -- orientation quaternion
    latitude REAL, longitude REAL, altitude REAL  -- WGS-84 degrees, metres
);
CREATE INDEX places_by_stamp ON places (stamp_ns);
"""
_QUATERNION_NORM_TOLERANCE = 1e-3


def _finite(values: Sequence[float] | None, size: int, what: str) -> tuple[float, ...] | None:
    if values is None:
        return None
    floats = tuple(float(v) for v in values)
    if len(floats) != size or not all(math.isfinite(v) for v in floats):
        msg = f'Place.{what}: expected {size} finite numbers or None, got {values!r}'
        raise DatabaseError(msg)
    return floats


@dataclass(frozen=True)
class Place:
    """What is known about where and when one descriptor was taken."""

    stamp_ns: int
    source_bag: str | None = None
    topic: str | None = None
    sequence: str | None = None
    #: x, y, z in metres in a local metric frame
    position: tuple[float, float, float] | None = None
    #: quaternion x, y, z, w (unit norm)
    orientation: tuple[float, float, float, float] | None = None
    latitude: float | None = None
    longitude: float | None = None
    altitude: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.stamp_ns, bool) or not isinstance(self.stamp_ns, (int, np.integer)):
            msg = f'Place.stamp_ns: expected integer nanoseconds, got {self.stamp_ns!r}'
            raise DatabaseError(msg)
        if not 0 <= self.stamp_ns <= MAX_STAMP_NS:  # a place the candidates cloud could never publish
            msg = f'Place.stamp_ns: expected nanoseconds since the Unix epoch, 0..{MAX_STAMP_NS}, got {self.stamp_ns}'
            raise DatabaseError(msg)
        object.__setattr__(self, 'stamp_ns', int(self.stamp_ns))
        object.__setattr__(self, 'position', _finite(self.position, 3, 'position'))
        orientation = _finite(self.orientation, 4, 'orientation')
        if orientation is not None and abs(math.hypot(*orientation) - 1) > _QUATERNION_NORM_TOLERANCE:
            msg = f'Place.orientation: expected a unit quaternion (x, y, z, w), got {orientation}'
            raise DatabaseError(msg)
        object.__setattr__(self, 'orientation', orientation)
        for name, bound in (('latitude', 90.0), ('longitude', 180.0), ('altitude', math.inf)):
            value = getattr(self, name)
            if value is None:
                continue
            if not math.isfinite(float(value)) or abs(float(value)) > bound:
                msg = f'Place.{name}: expected a finite value within +-{bound} or None, got {value!r}'
                raise DatabaseError(msg)
            object.__setattr__(self, name, float(value))
        if (self.latitude is None) != (self.longitude is None):
            msg = 'Place: latitude and longitude must be given together'
            raise DatabaseError(msg)

    def _row(self, place_id: int) -> tuple:
        position = self.position or (None,) * 3
        orientation = self.orientation or (None,) * 4
        return (place_id, self.stamp_ns, self.source_bag, self.topic, self.sequence,
                *position, *orientation, self.latitude, self.longitude, self.altitude)

    @classmethod
    def _from_row(cls, row: Sequence) -> Place:
        position = None if row[5] is None else tuple(row[5:8])
        orientation = None if row[8] is None else tuple(row[8:12])
        return cls(stamp_ns=row[1], source_bag=row[2], topic=row[3], sequence=row[4],
                   position=position, orientation=orientation,
                   latitude=row[12], longitude=row[13], altitude=row[14])


class PlaceTable:
    """In-memory SQLite place table; every call holds the table's own lock."""

    def __init__(self, connection: sqlite3.Connection | None = None) -> None:
        self._lock = threading.Lock()
        if connection is None:
            connection = _memory_connection()
            connection.executescript(_SCHEMA)
            connection.execute(f'PRAGMA user_version = {SCHEMA_VERSION}')
        self._connection = connection

    def __len__(self) -> int:
        with self._lock:
            return self._connection.execute('SELECT COUNT(*) FROM places').fetchone()[0]

    def insert(self, first_id: int, places: Iterable[Place]) -> None:
        """Insert places with consecutive ids from ``first_id`` (one transaction)."""
        rows = [place._row(first_id + offset) for offset, place in enumerate(places)]
        marks = ', '.join('?' * len(_COLUMNS))
        with self._lock, self._connection:
            self._connection.executemany(f'INSERT INTO places VALUES ({marks})', rows)

    def delete_from(self, first_id: int) -> None:
        """Remove ids >= ``first_id`` (undo of an insert whose index add failed)."""
        with self._lock, self._connection:
            self._connection.execute('DELETE FROM places WHERE id >= ?', (first_id,))

    def get(self, ids: Sequence[int]) -> list[Place]:
        """Places of ``ids`` in the order given; DatabaseError naming an unknown id."""
        wanted = [int(i) for i in ids]
        found: dict[int, Place] = {}
        with self._lock:
            for start in range(0, len(wanted), 500):  # stay below SQLite's variable limit
                chunk = wanted[start:start + 500]
                marks = ', '.join('?' * len(chunk))
                for row in self._connection.execute(
                        f'SELECT * FROM places WHERE id IN ({marks})', chunk):
                    found[row[0]] = Place._from_row(row)
        missing = [i for i in wanted if i not in found]
        if missing:
            msg = f'unknown place id(s) {missing[:10]}; the database holds ids 0..{len(self) - 1}'
            raise DatabaseError(msg)
        return [found[i] for i in wanted]

    def stamps_ns(self) -> np.ndarray:
        """All stamps in id order (int64)."""
        with self._lock:
            rows = self._connection.execute('SELECT stamp_ns FROM places ORDER BY id')
            return np.fromiter((row[0] for row in rows), dtype=np.int64)

    def copy_rows_from(self, other: PlaceTable, id_offset: int) -> None:
        """Append every row of ``other`` with its id shifted by ``id_offset``."""
        with other._lock:
            rows = other._connection.execute('SELECT * FROM places ORDER BY id').fetchall()
        shifted = [(row[0] + id_offset, *row[1:]) for row in rows]
        marks = ', '.join('?' * len(_COLUMNS))
        with self._lock, self._connection:
            self._connection.executemany(f'INSERT INTO places VALUES ({marks})', shifted)

    def write(self, path: Path) -> None:
        """Write the table to a new SQLite file at ``path`` (the caller fsyncs and renames).

        The file is created here with mode 0o666 for the umask to mask, like the other
        files of a map (SQLite itself would create it 0o644 whatever the umask); SQLite
        takes an empty file as an empty database.
        """
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666))
        target = sqlite3.connect(path)
        try:
            with self._lock:
                self._connection.backup(target)
        finally:
            target.close()

    @classmethod
    def read(cls, path: Path) -> PlaceTable:
        """Copy a saved table into memory, checking schema and contiguous ids."""
        memory = _memory_connection()
        try:
            source = sqlite3.connect(f'{path.resolve().as_uri()}?mode=ro', uri=True)  # never writes
            try:
                source.backup(memory)
            finally:
                source.close()
            version = memory.execute('PRAGMA user_version').fetchone()[0]
            columns = tuple(row[1] for row in memory.execute('PRAGMA table_info(places)'))
            low, high, count = memory.execute('SELECT MIN(id), MAX(id), COUNT(*) FROM places').fetchone()
        except sqlite3.DatabaseError as err:
            msg = f'{path}: not a readable SQLite place table ({err})'
            raise CorruptDatabaseError(msg) from err
        if version != SCHEMA_VERSION or columns != _COLUMNS:
            msg = (f'{path}: place table schema version {version} with columns {columns}; '
                   f'expected version {SCHEMA_VERSION} with columns {_COLUMNS}')
            raise CorruptDatabaseError(msg)
        if count and (low != 0 or high != count - 1):
            msg = f'{path}: place ids span {low}..{high} for {count} rows; expected 0..{count - 1}'
            raise CorruptDatabaseError(msg)
        _check_stamps(memory, path)
        _check_places(memory, path)
        return cls(memory)


def _check_stamps(connection: sqlite3.Connection, path: Path) -> None:
    """Refuse a table with a stamp no place can have (see :class:`Place`), naming the first.

    The digests only say the file is the one saved: a map saved by a version that took
    negative image stamps, or edited and resealed, must fail here, at load, and not in
    every later query whose candidates include such a place.
    """
    bad, first = connection.execute(
        "SELECT COUNT(*), MIN(id) FROM places WHERE typeof(stamp_ns) != 'integer' OR stamp_ns < 0 OR stamp_ns > ?",
        (MAX_STAMP_NS,)).fetchone()
    if bad:
        value, kind = connection.execute('SELECT stamp_ns, typeof(stamp_ns) FROM places WHERE id = ?',
                                         (first,)).fetchone()
        msg = (f'{path}: {bad} place(s) have a stamp_ns that is not integer nanoseconds in 0..{MAX_STAMP_NS} '
               f'(first: place id {first}, stamp_ns {value!r} ({kind})); the map is refused, as no query could '
               'publish those places')
        raise CorruptDatabaseError(msg)


_REAL_COLUMNS = _COLUMNS[5:8] + _COLUMNS[8:12] + _COLUMNS[12:15]
# Rows that Place may refuse (a superset, found by SQLite without building a Place per row): a
# value of another type, an infinite one, a partial position or orientation, a latitude or
# longitude alone or out of range, an orientation whose squared norm is not about 1.
_SUSPECT_ROWS = ' OR '.join([
    *(f"typeof({name}) NOT IN ('real', 'integer', 'null') OR abs({name}) > 1.7976931348623157e308"
      for name in _REAL_COLUMNS),
    'NOT ((x IS NULL AND y IS NULL AND z IS NULL) OR (x IS NOT NULL AND y IS NOT NULL AND z IS NOT NULL))',
    'NOT ((qx IS NULL AND qy IS NULL AND qz IS NULL AND qw IS NULL) OR '
    '(qx IS NOT NULL AND qy IS NOT NULL AND qz IS NOT NULL AND qw IS NOT NULL))',
    'abs(qx * qx + qy * qy + qz * qz + qw * qw - 1) > 1e-3',
    '(latitude IS NULL) != (longitude IS NULL) OR abs(latitude) > 90 OR abs(longitude) > 180',
])


def _check_places(connection: sqlite3.Connection, path: Path) -> None:
    """Refuse a table with a row that is no :class:`Place`, naming the first, as :func:`_check_stamps` does.

    Without it such a map loads and every query whose candidates include the row fails
    (``x`` as TEXT, for one). SQLite picks the suspect rows; each becomes a Place, which
    says what is wrong.
    """
    for row in connection.execute(f'SELECT * FROM places WHERE {_SUSPECT_ROWS} ORDER BY id'):
        try:
            Place._from_row(row)
        except (DatabaseError, TypeError, ValueError) as err:
            msg = (f'{path}: place id {row[0]} is not a valid place ({type(err).__name__}: {err}); the map is '
                   'refused, as every query that finds that place would fail')
            raise CorruptDatabaseError(msg) from err


def _memory_connection() -> sqlite3.Connection:
    # One connection shared by the node's threads; PlaceTable serializes access itself.
    return sqlite3.connect(':memory:', check_same_thread=False)
