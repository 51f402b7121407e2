"""On-disk form of a place database: writing one version folder, finding and verifying it.

Kept apart from the in-memory API so that the checks a loader makes are in one place:
the pointer names a version, the manifest parses and is unedited, the caller's model
and dimension match, every file has its recorded size and SHA-256 (checked before FAISS
or SQLite parse it, so a truncated file is reported as such, not as a parser crash), and
the index, the manifest and the place table agree on the place count.

A forged map can pass the digests (resealed), so the index files' content is bounded too,
before FAISS allocates anything: their headers must claim the manifest's dimension and
place count (none for ``trained.faiss``), and FAISS is told that no vector in a file may
be longer than the file itself (an honest one is stored inline), so a claim of 128 GiB in
a small file is refused instead of allocated.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import faiss
import numpy as np

from fe_fusion_vpr_ros.atomic import current_version
from fe_fusion_vpr_ros.database.errors import (
    CorruptDatabaseError,
    DatabaseError,
    IncompatibleDatabaseError,
)
from fe_fusion_vpr_ros.database.index_types import load_allocation_bytes
from fe_fusion_vpr_ros.database.manifest import MANIFEST_NAME, Manifest, file_digest
from fe_fusion_vpr_ros.database.metadata import PlaceTable
from fe_fusion_vpr_ros.errors import AtomicWriteError
from fe_fusion_vpr_ros.matching import THUMBNAIL_DIM
from fe_fusion_vpr_ros.verification import FeatureFormatError, PlaceFeatures, pack_features, unpack_features

__all__ = ['FEATURES_NAME', 'INDEX_NAME', 'StoredDatabase', 'TABLE_NAME', 'THUMBNAILS_NAME', 'TRAINED_NAME',
           'bounded_index', 'read_manifest', 'read_version', 'resolve_version', 'write_version']

INDEX_NAME = 'index.faiss'
TRAINED_NAME = 'trained.faiss'
TABLE_NAME = 'places.sqlite'
#: Geometric-verification features of the places (:func:`pack_features`); only in maps that have any.
FEATURES_NAME = 'features.npz'
#: SAD-baseline thumbnails (``ids`` int64, ``values`` float32 (m, 3072)); only in maps that have any.
THUMBNAILS_NAME = 'thumbnails.npz'
_DATA_FILES = (INDEX_NAME, TRAINED_NAME, TABLE_NAME)
#: Every FAISS index header: a fourcc, then ``d`` (int32) and ``ntotal`` (int64), little-endian.
_HEADER = struct.Struct('<4siq')
#: FAISS's vector size limit is process-wide: reads that lower it take turns.
_BOUNDED_READS = threading.Lock()


@dataclass(frozen=True)
class StoredDatabase:
    """The verified parts of one saved version."""

    manifest: Manifest
    index: faiss.Index
    trained: bytes
    table: PlaceTable
    features: list[PlaceFeatures | None]  # one per place; all None when the map stores none
    thumbnails: list[np.ndarray | None]  # one per place; all None when the map stores none


def write_version(build: Path, manifest: Manifest, index: faiss.Index, trained: bytes,
                  table: PlaceTable, features: list[PlaceFeatures | None],
                  thumbnails: list[np.ndarray | None]) -> None:
    """Write all files into ``build``; the manifest, with the files' digests, comes last.

    ``features.npz`` and ``thumbnails.npz`` are written only when some place has them, so
    a map without verification data or thumbnails stays byte-for-byte what it was before
    either existed.
    """
    faiss.write_index(index, str(build / INDEX_NAME))
    (build / TRAINED_NAME).write_bytes(trained)
    table.write(build / TABLE_NAME)
    names = _DATA_FILES
    if any(place is not None for place in features):
        with open(build / FEATURES_NAME, 'wb') as stream:  # a file object: np.savez adds no suffix
            np.savez(stream, **pack_features(features))
        names = (*names, FEATURES_NAME)
    stored = [place for place, thumbnail in enumerate(thumbnails) if thumbnail is not None]
    if stored:
        with open(build / THUMBNAILS_NAME, 'wb') as stream:
            np.savez(stream, ids=np.asarray(stored, dtype=np.int64),
                     values=np.stack([thumbnails[place] for place in stored]).astype(np.float32))
        names = (*names, THUMBNAILS_NAME)
    digests = tuple(file_digest(build / name) for name in names)
    (build / MANIFEST_NAME).write_text(manifest.with_files(digests).to_json(), encoding='utf-8')


def resolve_version(root: Path) -> Path:
    """The current version folder of the database directory ``root``."""
    if not root.is_dir():
        msg = f'{root}: no place database here (not a directory)'
        raise DatabaseError(msg)
    try:
        version = current_version(root)
    except AtomicWriteError as err:
        raise CorruptDatabaseError(str(err)) from err
    if version is None:
        msg = f'{root}: not a place database (no CURRENT pointer; was it ever saved completely?)'
        raise DatabaseError(msg)
    return version


def read_manifest(version: Path) -> Manifest:
    """Parse and self-check ``version/manifest.json``."""
    path = version / MANIFEST_NAME
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError as err:
        msg = f'{path}: missing'
        raise CorruptDatabaseError(msg) from err
    except (OSError, UnicodeDecodeError) as err:
        msg = f'{path}: unreadable ({err})'
        raise CorruptDatabaseError(msg) from err
    return Manifest.from_json(text, source=path)


def _check_expected(manifest: Manifest, path: Path, model_fingerprint: str | None,
                    dimension: int | None) -> None:
    if model_fingerprint is not None and manifest.model_fingerprint != model_fingerprint:
        msg = (f'{path}: built for model fingerprint {manifest.model_fingerprint}, but the caller '
               f'expects {model_fingerprint}; rebuild the map with this model or load its checkpoint')
        raise IncompatibleDatabaseError(msg)
    if dimension is not None and manifest.dimension != dimension:
        msg = (f'{path}: holds {manifest.dimension}-d descriptors, but the caller expects '
               f'dimension {dimension}')
        raise IncompatibleDatabaseError(msg)


def _verify_file(manifest: Manifest, path: Path, manifest_path: Path) -> None:
    recorded = manifest.digest_of(path.name, source=manifest_path)
    try:
        actual = file_digest(path)
    except FileNotFoundError as err:
        msg = f'{path}: missing (listed in {manifest_path})'
        raise CorruptDatabaseError(msg) from err
    if actual.size_bytes != recorded.size_bytes:
        msg = (f'{path}: {actual.size_bytes} bytes, but the manifest records {recorded.size_bytes}; '
               'the file is truncated or was replaced')
        raise CorruptDatabaseError(msg)
    if actual.sha256 != recorded.sha256:
        msg = (f'{path}: SHA-256 {actual.sha256}, but the manifest records {recorded.sha256}; '
               'the file was edited or damaged')
        raise CorruptDatabaseError(msg)


def read_version(version: Path, model_fingerprint: str | None, dimension: int | None) -> StoredDatabase:
    """Verify and load one version folder."""
    manifest_path = version / MANIFEST_NAME
    manifest = read_manifest(version)
    _check_expected(manifest, manifest_path, model_fingerprint, dimension)
    listed = {digest.name for digest in manifest.files}
    has_features, has_thumbnails = FEATURES_NAME in listed, THUMBNAILS_NAME in listed
    optional = (FEATURES_NAME,) * has_features + (THUMBNAILS_NAME,) * has_thumbnails
    for name in (*_DATA_FILES, *optional):
        _verify_file(manifest, version / name, manifest_path)
    index_path = version / INDEX_NAME
    try:
        with open(index_path, 'rb') as stream:
            header = stream.read(_HEADER.size)
        trained = (version / TRAINED_NAME).read_bytes()
    except OSError as err:  # e.g. a version retired by a concurrent save: the loader retries
        msg = f'{version}: cannot read the index files ({err})'
        raise CorruptDatabaseError(msg) from err
    _check_header(index_path, header, manifest, manifest_path, places=manifest.place_count)
    _check_header(version / TRAINED_NAME, trained, manifest, manifest_path, places=0)
    derived = load_allocation_bytes(manifest.index)
    index = bounded_index(index_path, allowance=derived)
    bounded_index(trained, version / TRAINED_NAME, allowance=derived)
    table = PlaceTable.read(version / TABLE_NAME)
    counts = {f'{index_path} ntotal': index.ntotal, f'{manifest_path} place_count': manifest.place_count,
              f'{version / TABLE_NAME} rows': len(table)}
    if len(set(counts.values())) != 1:
        msg = 'place counts disagree: ' + ', '.join(f'{what} = {n}' for what, n in counts.items())
        raise CorruptDatabaseError(msg)
    if index.d != manifest.dimension:
        msg = f'{index_path}: index dimension {index.d}, but {manifest_path} records {manifest.dimension}'
        raise CorruptDatabaseError(msg)
    features: list[PlaceFeatures | None] = [None] * index.ntotal
    if has_features:
        features_path = version / FEATURES_NAME
        try:
            with np.load(features_path, allow_pickle=False) as arrays:
                features = unpack_features(arrays, count=index.ntotal)
        except (FeatureFormatError, OSError, ValueError) as err:
            msg = f'{features_path}: unreadable place features ({err})'
            raise CorruptDatabaseError(msg) from err
    thumbnails = _read_thumbnails(version / THUMBNAILS_NAME, index.ntotal) if has_thumbnails else [None] * index.ntotal
    return StoredDatabase(manifest=manifest, index=index, trained=trained, table=table, features=features,
                          thumbnails=thumbnails)


def _check_header(path: Path, data: bytes, manifest: Manifest, manifest_path: Path, *, places: int) -> None:
    """Refuse an index file whose header claims another dimension or place count than the manifest."""
    if len(data) < _HEADER.size:
        msg = f'{path}: {len(data)} bytes, too short for a FAISS index header ({_HEADER.size} bytes)'
        raise CorruptDatabaseError(msg)
    _, dimension, count = _HEADER.unpack_from(data)
    if dimension != manifest.dimension or count != places:
        msg = (f'{path}: its header claims {count} vectors of dimension {dimension}, but {manifest_path} records '
               f'{places} of dimension {manifest.dimension} (place_count x dimension x float32 = '
               f'{places * manifest.dimension * 4} bytes); a forged or damaged index, refused before FAISS reads it')
        raise CorruptDatabaseError(msg)


def bounded_index(data: Path | bytes, source: Path | str = '', *, allowance: int = 0) -> faiss.Index:
    """The FAISS index in file ``data`` (or serialized in bytes), refused when a vector claims more than its size.

    FAISS allocates a vector's claimed size before reading it; capping that size at the
    file's length (an honest vector is stored inline, so it always fits) turns a forged
    claim into an error instead of a gigabyte allocation. ``allowance`` raises the cap for
    what FAISS derives at load (:func:`load_allocation_bytes`); ``source`` names bytes in errors.
    """
    source = source or data
    try:
        size = data.stat().st_size if isinstance(data, Path) else len(data)
    except OSError as err:  # e.g. a version retired by a concurrent save since its headers were read
        msg = f'{source}: cannot read the index ({err})'
        raise CorruptDatabaseError(msg) from err
    limit = max(size, allowance, 1)
    with _BOUNDED_READS:
        previous = faiss.get_deserialization_vector_byte_limit()
        faiss.set_deserialization_vector_byte_limit(limit)
        try:
            if isinstance(data, Path):
                return faiss.read_index(str(data))  # from the file: no second copy of a large map
            return faiss.deserialize_index(np.frombuffer(data, dtype=np.uint8))
        except (RuntimeError, OSError) as err:
            if 'deserialization' in str(err) and 'limit' in str(err):  # FAISS's own words for the cap
                allowed = f"the file's {size} bytes" + (f' ({limit} for its index type)' if limit > size else '')
                msg = (f'{source}: a FAISS vector in it claims more than {allowed}; a forged or damaged index, '
                       'refused before allocating it')
                raise CorruptDatabaseError(msg) from err
            msg = f'{source}: FAISS cannot read the index ({err})'
            raise CorruptDatabaseError(msg) from err
        except MemoryError as err:  # a claim within the file's size that still does not fit in memory
            msg = f'{source}: FAISS ran out of memory reading it ({size} bytes on disk)'
            raise CorruptDatabaseError(msg) from err
        finally:
            faiss.set_deserialization_vector_byte_limit(previous)


def _read_thumbnails(path: Path, count: int) -> list[np.ndarray | None]:
    """The per-place thumbnails of ``path``, checked against the place count before use."""
    try:
        with np.load(path, allow_pickle=False) as arrays:
            ids, values = arrays['ids'], arrays['values']
    except (KeyError, OSError, ValueError) as err:
        msg = f'{path}: unreadable place thumbnails ({err})'
        raise CorruptDatabaseError(msg) from err
    valid = (ids.ndim == 1 and ids.dtype == np.int64 and values.shape == (len(ids), THUMBNAIL_DIM)
             and values.dtype == np.float32 and len(np.unique(ids)) == len(ids)
             and (len(ids) == 0 or (ids.min() >= 0 and ids.max() < count)) and np.isfinite(values).all())
    if not valid:
        msg = (f'{path}: expected unique int64 place ids below {count} and finite float32 thumbnails of '
               f'{THUMBNAIL_DIM} values, got ids {ids.dtype} {ids.shape} and values {values.dtype} {values.shape}')
        raise CorruptDatabaseError(msg)
    thumbnails: list[np.ndarray | None] = [None] * count
    for place, thumbnail in zip(ids.tolist(), values, strict=True):
        thumbnails[place] = thumbnail
    return thumbnails
