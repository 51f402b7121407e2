"""The place database: L2-normalized descriptors in FAISS, one SQLite row per place.

The map the node queries and the offline tools build. Place ids are FAISS row numbers,
0..n-1 in insertion order, and index the SQLite table. Similarity is the inner product of
L2-normalized descriptors (cosine). Every array is checked (type, shape, dimension,
finite, non-zero) before FAISS sees it, so a descriptor from another model is refused
with a message instead of tripping an assertion deep inside FAISS.

Threads: one writer (``add``, ``append``, ``set_search_params``) and any number of
concurrent readers (``search``, ``places``, ``save``) share a writer-preferring
readers-writer lock (:mod:`.locking`); FAISS searches run in parallel with the GIL
released, an add waits for running searches and blocks new ones while it runs. ``save``
is a reader, so queries go on while a map is written.

OpenMP: batches of fewer than ``_TEAM_MIN_QUERIES`` queries run on the calling thread alone
(:func:`fe_fusion_vpr_ros.openmp.calling_thread_only`: a thread team costs a small search
tens of milliseconds on a loaded machine).

Writers of one map (optimistic concurrency): a database remembers, for each map directory
it was loaded from or saved to, the version it saw there. ``save`` compares that with the
version current when it takes the directory's writer lock and raises
:class:`ConcurrentWriteError`, writing nothing, when another process (or another database
object) published in between: two processes that each load, add to and save one map never
silently lose one writer's places; the second one is told, and still holds its places. A
database that never saw the directory (from :meth:`PlaceDatabase.create`, or loaded from
elsewhere) is refused the same way when the directory holds a version: a second node
started without a map would otherwise replace the first one's. Replacing a map on purpose
is ``save(path, replace=True)``.

Directory layout (a versioned directory, :func:`fe_fusion_vpr_ros.atomic.versioned_directory`)::

    MAP/CURRENT                      name of the complete version, replaced atomically
    MAP/v000003-1a2b3c4d/manifest.json   format, dimension, fingerprint, index, digests
    MAP/v000003-1a2b3c4d/index.faiss     faiss.write_index of the populated index
    MAP/v000003-1a2b3c4d/trained.faiss   the trained, empty index (for append/create_like)
    MAP/v000003-1a2b3c4d/places.sqlite   the place table
    MAP/v000003-1a2b3c4d/features.npz    geometric-verification features (only when some place has them)
    MAP/v000003-1a2b3c4d/thumbnails.npz  SAD-baseline thumbnails (only when some place has them)

Verification features (:class:`~fe_fusion_vpr_ros.verification.PlaceFeatures`, ORB
keypoints and descriptors, about 50 KiB per place) are optional per place: ``add`` takes
them beside the descriptors, :meth:`PlaceDatabase.features` returns them by id (``None``
for a place added without). They are kept in memory and saved with the same digests as
the other files. SAD thumbnails (:mod:`fe_fusion_vpr_ros.matching.sad`, 12 KiB per place)
are optional per place in the same way, so a map can be scored against the pixel baseline
without its reference bag.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import faiss
import numpy as np

from fe_fusion_vpr_ros import __version__
from fe_fusion_vpr_ros.atomic import CURRENT_POINTER, versioned_directory
from fe_fusion_vpr_ros.database.errors import (
    ConcurrentWriteError,
    CorruptDatabaseError,
    DatabaseError,
    IncompatibleDatabaseError,
)
from fe_fusion_vpr_ros.database.exclusion import TemporalExclusion, eligible_selector
from fe_fusion_vpr_ros.database.index_types import (
    IndexSpec,
    build_index,
    drop_training_state,
    load_allocation_bytes,
    merge_index,
    search_parameters,
)
from fe_fusion_vpr_ros.database.locking import ReadWriteLock
from fe_fusion_vpr_ros.database.manifest import Manifest, validate_fingerprint
from fe_fusion_vpr_ros.database.metadata import Place, PlaceTable
from fe_fusion_vpr_ros.database.stamps import StampLog
from fe_fusion_vpr_ros.database.storage import bounded_index, read_version, resolve_version, write_version
from fe_fusion_vpr_ros.database.validation import as_descriptors
from fe_fusion_vpr_ros.errors import AtomicWriteError
from fe_fusion_vpr_ros.matching import THUMBNAIL_DIM
from fe_fusion_vpr_ros.openmp import calling_thread_only
from fe_fusion_vpr_ros.verification import PlaceFeatures

__all__ = ['PlaceDatabase', 'SearchResult']

_LOAD_ATTEMPTS = 5  # versions a load may see retired under it before giving up
_TEAM_MIN_QUERIES = 16


def _read_pointer(root: Path) -> str | None:
    try:
        return (root / CURRENT_POINTER).read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError):
        return None


@contextlib.contextmanager
def _openmp_threads_for(queries: int) -> Iterator[None]:
    """Search a small batch on the calling thread only (see the module docstring)."""
    if queries >= _TEAM_MIN_QUERIES:
        yield
        return
    with calling_thread_only():
        yield


@dataclass(frozen=True)
class SearchResult:
    """Matches of one query, best first; fewer than k when fewer places qualify."""

    ids: np.ndarray  # int64 place ids
    similarities: np.ndarray  # float32 cosine similarities (PQ estimates for ivfpq without rerank)
    stamps_ns: np.ndarray  # int64 stamps of the matched places


class PlaceDatabase:
    """A map of places; build with :meth:`create` or :meth:`load`, never directly."""

    def __init__(self, *, dimension: int, model_fingerprint: str, spec: IndexSpec,
                 index: faiss.Index, trained: bytes, table: PlaceTable, stamps: StampLog,
                 features: list[PlaceFeatures | None] | None = None,
                 thumbnails: list[np.ndarray | None] | None = None) -> None:
        self._dimension = dimension
        self._fingerprint = model_fingerprint
        self._spec = spec
        self._index = index
        self._trained = trained
        self._table = table
        self._stamps = stamps
        self._features: list[PlaceFeatures | None] = features if features is not None else [None] * index.ntotal
        self._thumbnails: list[np.ndarray | None] = (thumbnails if thumbnails is not None
                                                     else [None] * index.ntotal)
        self.reference_frame: dict[str, Any] = {}  # see Manifest.reference_frame
        self._lock = ReadWriteLock()
        self._save_mutex = threading.Lock()
        # Resolved map directory -> the version this database was loaded from or last saved
        # there (written under _save_mutex): what save checks before it replaces a version.
        self._seen_versions: dict[Path, str] = {}

    # ---------------------------------------------------------------- construction
    @classmethod
    def create(cls, dimension: int, model_fingerprint: str, index: IndexSpec | str = 'exact', *,
               training_descriptors: np.ndarray | None = None) -> PlaceDatabase:
        """An empty database for ``dimension``-d descriptors of the model ``model_fingerprint``.

        ``index`` is an index type name or an :class:`IndexSpec` with parameters. Types
        that need training (``ivfpq``, any ``pca_dim``) train on ``training_descriptors``
        (ignored by the others); the trained empty index is kept, so
        :meth:`create_like` makes compatible maps for :meth:`append`.
        """
        if isinstance(dimension, bool) or not isinstance(dimension, int) or dimension < 1:
            msg = f'dimension: expected a positive integer, got {dimension!r}'
            raise DatabaseError(msg)
        validate_fingerprint(model_fingerprint)
        spec = index if isinstance(index, IndexSpec) else IndexSpec(kind=index)
        faiss_index = build_index(spec, dimension)
        if spec.min_training:
            if training_descriptors is None:
                msg = (f'index type {spec.kind!r} ({spec.factory_string}) needs training: pass '
                       f'training_descriptors, at least {spec.min_training} of dimension {dimension}')
                raise DatabaseError(msg)
            training = as_descriptors(training_descriptors, dimension, 'training_descriptors')
            if len(training) < spec.min_training:
                msg = (f'training_descriptors: index type {spec.kind!r} ({spec.factory_string}) '
                       f'needs at least {spec.min_training}, got {len(training)}')
                raise DatabaseError(msg)
            faiss_index.train(training)
            drop_training_state(faiss_index)
        trained = faiss.serialize_index(faiss_index).tobytes()
        # Use the index as FAISS reads it back (index_factory's IndexFlat with an IP metric
        # reads back as IndexFlatIP), so built, loaded and create_like maps merge alike.
        faiss_index = bounded_index(trained, 'the trained index', allowance=load_allocation_bytes(spec))
        return cls(dimension=dimension, model_fingerprint=model_fingerprint, spec=spec,
                   index=faiss_index, trained=trained, table=PlaceTable(), stamps=StampLog())

    def create_like(self) -> PlaceDatabase:
        """An empty database with this one's model, index type and training."""
        index = bounded_index(self._trained, 'the trained index', allowance=load_allocation_bytes(self._spec))
        return PlaceDatabase(dimension=self._dimension, model_fingerprint=self._fingerprint,
                             spec=self._spec, index=index, trained=self._trained,
                             table=PlaceTable(), stamps=StampLog())

    # ---------------------------------------------------------------- properties
    def __len__(self) -> int:
        return self._index.ntotal

    @property
    def dimension(self) -> int:
        """Descriptor dimension (before any PCA of the index)."""
        return self._dimension

    @property
    def model_fingerprint(self) -> str:
        """Fingerprint of the model whose descriptors this map holds."""
        return self._fingerprint

    @property
    def index_spec(self) -> IndexSpec:
        """Index type and parameters."""
        return self._spec

    @property
    def stamps_ns(self) -> np.ndarray:
        """Stamps of all places in id order (a copy)."""
        with self._lock.read():
            return self._stamps.view().copy()

    def manifest(self) -> Manifest:
        """The manifest this database would be saved with (without file digests)."""
        return Manifest(dimension=self._dimension, model_fingerprint=self._fingerprint,
                        index=self._spec, place_count=len(self),
                        training_sha256=hashlib.sha256(self._trained).hexdigest(),
                        created_by=f'fe_fusion_vpr_ros {__version__}', reference_frame=dict(self.reference_frame))

    # ---------------------------------------------------------------- writing
    def add(self, descriptors: np.ndarray, places: Sequence[Place],
            features: Sequence[PlaceFeatures | None] | None = None,
            thumbnails: Sequence[np.ndarray | None] | np.ndarray | None = None) -> np.ndarray:
        """Add descriptors (n, d) or (d,) with one :class:`Place` each; returns their ids.

        ``features``: one :class:`PlaceFeatures` (or ``None``) per place, for geometric
        verification; ``thumbnails``: one SAD thumbnail (or ``None``) per place, for the
        pixel baseline; omitted, the places have none.
        """
        vectors = as_descriptors(descriptors, self._dimension, 'descriptors')
        places = list(places)
        if len(places) != len(vectors):
            msg = f'add: got {len(vectors)} descriptors but {len(places)} places'
            raise DatabaseError(msg)
        if not all(isinstance(place, Place) for place in places):
            msg = 'add: places must be fe_fusion_vpr_ros.database.Place objects'
            raise DatabaseError(msg)
        features = [None] * len(places) if features is None else list(features)
        if len(features) != len(places):
            msg = f'add: got {len(places)} places but {len(features)} feature entries'
            raise DatabaseError(msg)
        if not all(item is None or isinstance(item, PlaceFeatures) for item in features):
            msg = 'add: features must be fe_fusion_vpr_ros.verification.PlaceFeatures objects or None'
            raise DatabaseError(msg)
        thumbnails = _checked_thumbnails(thumbnails, len(places))
        stamps = np.fromiter((place.stamp_ns for place in places), dtype=np.int64, count=len(places))
        with self._lock.write():
            first = self._index.ntotal
            self._table.insert(first, places)
            try:
                self._index.add(vectors)
            except BaseException:
                self._table.delete_from(first)
                raise
            self._stamps.extend(stamps)
            self._features.extend(features)
            self._thumbnails.extend(thumbnails)
        return np.arange(first, first + len(vectors), dtype=np.int64)

    def append(self, other: PlaceDatabase) -> np.ndarray:
        """Append every place of ``other`` (same model and training); returns their new ids."""
        if other is self:
            msg = 'append: cannot append a database to itself'
            raise DatabaseError(msg)
        self._check_compatible(other)
        with other._lock.read(), self._lock.write():
            first = self._index.ntotal
            self._table.copy_rows_from(other._table, first)
            try:
                merge_index(self._index, other._index)
            except BaseException:
                self._table.delete_from(first)
                raise
            self._stamps.extend(other._stamps.view())
            self._features.extend(other._features)
            self._thumbnails.extend(other._thumbnails)
            return np.arange(first, self._index.ntotal, dtype=np.int64)

    def _check_compatible(self, other: PlaceDatabase) -> None:
        pairs = (('dimension', self._dimension, other._dimension),
                 ('model fingerprint', self._fingerprint, other._fingerprint),
                 ('index type', self._spec.factory_string, other._spec.factory_string),
                 ('training digest', hashlib.sha256(self._trained).hexdigest(),
                  hashlib.sha256(other._trained).hexdigest()))
        for what, mine, theirs in pairs:
            if mine != theirs:
                msg = (f'append: {what} differs (this database {mine}, other {theirs}); build the '
                       'other map with PlaceDatabase.create_like() of this one')
                raise IncompatibleDatabaseError(msg)

    def rebuild_index(self, index: IndexSpec | str) -> None:
        """Move every place into a new index of type ``index``, while searches and adds go on.

        For a map that outgrows exact search (a slam map): the vectors are read back from the
        current index under the read lock, the new index is trained (where its type needs it)
        and filled with no lock held, and the places added meanwhile are moved over under the
        write lock just before the swap, so no search or add waits for the build. Only indexes
        that keep the full vectors (``exact``, ``hnsw`` without ``pca_dim``) can be rebuilt.
        """
        spec = index if isinstance(index, IndexSpec) else IndexSpec(kind=index)
        with self._lock.read():
            count = self._index.ntotal
            vectors = self._stored_vectors(0, count, 'rebuild_index')
        fresh = PlaceDatabase.create(self._dimension, self._fingerprint, spec,
                                     training_descriptors=vectors if spec.min_training else None)
        fresh._index.add(vectors)
        with self._lock.write():
            if self._index.ntotal > count:
                fresh._index.add(self._stored_vectors(count, self._index.ntotal, 'rebuild_index'))
            self._index, self._spec, self._trained = fresh._index, fresh._spec, fresh._trained

    def _require_full_vectors(self, caller: str) -> None:
        if not self._spec.keeps_vectors:
            msg = f'{caller}: a {self._spec.factory_string} index does not keep the full vectors to read back'
            raise DatabaseError(msg)

    def _stored_vectors(self, start: int, stop: int, caller: str) -> np.ndarray:
        self._require_full_vectors(caller)
        if stop <= start:
            return np.empty((0, self._dimension), dtype=np.float32)
        return self._index.reconstruct_n(start, stop - start)

    def set_search_params(self, **changes: int) -> None:
        """Change search-time parameters (``ef_search`` for hnsw, ``nprobe`` for ivfpq)."""
        spec = self._spec.with_search_params(**changes)
        with self._lock.write():
            self._spec = spec

    # ---------------------------------------------------------------- reading
    def places(self, ids: Sequence[int] | np.ndarray) -> list[Place]:
        """Metadata of the places ``ids``, in that order."""
        return self._table.get(np.asarray(ids, dtype=np.int64).ravel().tolist())

    def features(self, ids: Sequence[int] | np.ndarray) -> list[PlaceFeatures | None]:
        """Verification features of the places ``ids``, in that order; ``None`` where a place has none."""
        with self._lock.read():
            return [self._features[row] for row in _place_rows(ids, len(self._features), 'features').tolist()]

    def thumbnails(self, ids: Sequence[int] | np.ndarray) -> np.ndarray:
        """(len(ids), 3072) SAD thumbnails of the places ``ids``; raises when one has none."""
        with self._lock.read():
            rows = _place_rows(ids, len(self._thumbnails), 'thumbnails').tolist()
            missing = [row for row in rows if self._thumbnails[row] is None]
            if missing:
                msg = (f'thumbnails: {len(missing)} of the {len(rows)} places asked for (e.g. {missing[:5]}) have no '
                       'SAD thumbnail; build the map with build-map --thumbnails')
                raise DatabaseError(msg)
            if not rows:
                return np.zeros((0, THUMBNAIL_DIM), dtype=np.float32)
            return np.stack([self._thumbnails[row] for row in rows])

    @property
    def places_with_thumbnails(self) -> int:
        """How many places carry a SAD thumbnail."""
        with self._lock.read():
            return sum(item is not None for item in self._thumbnails)

    def descriptors(self, ids: Sequence[int] | np.ndarray | None = None) -> np.ndarray:
        """(len(ids), d) float32 descriptors of the places ``ids`` (default: all, in id order), read from the index.

        For matchers that compare a query with places the search did not return (sequence
        matching); only indexes that keep the full vectors (``exact``, ``hnsw`` without
        ``pca_dim``) can give them.
        """
        with self._lock.read():
            if ids is None:
                return self._stored_vectors(0, self._index.ntotal, 'descriptors')
            self._require_full_vectors('descriptors')
            rows = _place_rows(ids, self._index.ntotal, 'descriptors')
            if not rows.size:
                return np.empty((0, self._dimension), dtype=np.float32)
            return self._index.reconstruct_batch(rows)

    @property
    def places_with_features(self) -> int:
        """How many places carry verification features."""
        with self._lock.read():
            return sum(item is not None for item in self._features)

    def search(self, queries: np.ndarray, k: int = 10, *, min_similarity: float | None = None,
               exclusion: TemporalExclusion | None = None,
               query_stamps_ns: Sequence[int] | np.ndarray | None = None) -> list[SearchResult]:
        """Top-``k`` places for each query (n, d) or (d,), best first.

        Places excluded by ``exclusion`` are removed inside the FAISS search, before the top
        ``k`` is taken; results below ``min_similarity`` are dropped after it. A window
        exclusion needs ``query_stamps_ns``, one per query.
        """
        vectors = as_descriptors(queries, self._dimension, 'queries')
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            msg = f'search: k must be a positive integer, got {k!r}'
            raise DatabaseError(msg)
        stamps = None
        if exclusion is not None and exclusion.needs_query_stamp:
            if query_stamps_ns is None or len(query_stamps_ns) != len(vectors):
                given = None if query_stamps_ns is None else len(query_stamps_ns)
                msg = (f'search: a window exclusion needs query_stamps_ns, one per query: '
                       f'{len(vectors)} queries, {given} stamps')
                raise DatabaseError(msg)
            stamps = np.asarray(query_stamps_ns, dtype=np.int64)
        with self._lock.read():
            if exclusion is None or stamps is None:
                return self._search_rows(vectors, int(k), min_similarity, exclusion, None)
            return [self._search_rows(vector[None], int(k), min_similarity, exclusion, int(stamp))[0]
                    for vector, stamp in zip(vectors, stamps, strict=True)]

    def _search_rows(self, vectors: np.ndarray, k: int, min_similarity: float | None,
                     exclusion: TemporalExclusion | None, query_stamp: int | None) -> list[SearchResult]:
        empty = SearchResult(np.empty(0, np.int64), np.empty(0, np.float32), np.empty(0, np.int64))
        if self._index.ntotal == 0:
            return [empty] * len(vectors)
        selector = None
        if exclusion is not None:
            selector = eligible_selector(self._stamps.view(), self._stamps.is_sorted, exclusion,
                                         query_stamp)
            if selector is None:
                return [empty] * len(vectors)
        params = search_parameters(self._spec, self._index, selector)
        with _openmp_threads_for(len(vectors)):
            similarities, ids = self._index.search(vectors, k, params=params)
        all_stamps = self._stamps.view()
        results = []
        for row_ids, row_similarities in zip(ids, similarities, strict=True):
            keep = row_ids >= 0
            if min_similarity is not None:
                keep &= row_similarities >= min_similarity
            kept = row_ids[keep].astype(np.int64)
            results.append(SearchResult(kept, row_similarities[keep], all_stamps[kept]))
        return results

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike[str], *, replace: bool = False) -> Path:
        """Write the database atomically to the directory ``path``; returns the version folder.

        Readers of ``path`` (this or another process) see the old or the new complete
        version at every instant, also if this process is killed mid-save. Raises
        :class:`ConcurrentWriteError` and writes nothing when ``path`` holds a version this
        database did not load or save there last: another writer published since, or
        (unless ``replace``) this database never saw the map there (see the module
        docstring). A directory that lost its versions meanwhile is written again, as
        nothing there can be lost.
        """
        root = Path(path)
        try:
            key = root.resolve()
            with self._save_mutex:
                with self._lock.read(), versioned_directory(root) as build:
                    seen = self._seen_versions.get(key)
                    if build.previous is not None and build.previous != seen and not (seen is None and replace):
                        what = (f'another writer saved version {build.previous} after this database read version '
                                f'{seen} there' if seen is not None else
                                f'it holds version {build.previous}, which this database never loaded')
                        msg = (f'{root}: {what}; saving would discard the places in it, so nothing was written. '
                               f'Load {root} again and add the new places to it, or save this database elsewhere '
                               'and merge the two with PlaceDatabase.append'
                               + ('' if seen is not None else ' (or save with replace=True to replace it)'))
                        raise ConcurrentWriteError(msg)
                    write_version(build.path, self.manifest(), self._index, self._trained, self._table,
                                  self._features, self._thumbnails)
                self._seen_versions[key] = build.version
            return root / build.version
        except (AtomicWriteError, OSError, RuntimeError) as err:
            msg = f'{root}: cannot save the place database: {err}'
            raise DatabaseError(msg) from err

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, model_fingerprint: str | None,
             dimension: int | None) -> PlaceDatabase:
        """Load and verify a saved database.

        Checks the manifest, every file's size and SHA-256, that the index, the manifest and
        the place table agree on the count, and that the map was built for
        ``model_fingerprint`` with ``dimension`` (pass None to skip either check, e.g. in
        inspection tools). Raises :class:`CorruptDatabaseError` or
        :class:`IncompatibleDatabaseError` naming the file and both values.
        """
        root = Path(path)
        if model_fingerprint is not None:
            validate_fingerprint(model_fingerprint, what='load: model_fingerprint')
        for attempt in range(_LOAD_ATTEMPTS):
            pointer = _read_pointer(root)
            try:
                version = resolve_version(root)
                stored = read_version(version, model_fingerprint, dimension)
            except CorruptDatabaseError:
                # A concurrent save (another process) may have published a new version and
                # deleted this one while it was read: then the pointer has moved; retry.
                if attempt + 1 < _LOAD_ATTEMPTS and _read_pointer(root) != pointer:
                    continue
                raise
            manifest = stored.manifest
            database = cls(dimension=manifest.dimension, model_fingerprint=manifest.model_fingerprint,
                           spec=manifest.index, index=stored.index, trained=stored.trained,
                           table=stored.table, stamps=StampLog(stored.table.stamps_ns()),
                           features=stored.features, thumbnails=stored.thumbnails)
            database.reference_frame = dict(manifest.reference_frame)
            database._seen_versions[root.resolve()] = version.name
            return database
        msg = f'{root}: changed during {_LOAD_ATTEMPTS} load attempts'
        raise CorruptDatabaseError(msg)


def _place_rows(ids: Sequence[int] | np.ndarray, count: int, what: str) -> np.ndarray:
    """``ids`` as int64 row numbers, or a DatabaseError naming those outside a map of ``count`` places."""
    rows = np.asarray(ids, dtype=np.int64).ravel()
    bad = rows[(rows < 0) | (rows >= count)]
    if bad.size:
        msg = f'{what}: place ids {bad[:5].tolist()} are not in this map of {count} places'
        raise DatabaseError(msg)
    return rows


def _checked_thumbnails(thumbnails: Sequence[np.ndarray | None] | np.ndarray | None,
                        count: int) -> list[np.ndarray | None]:
    """One float32 (3072,) thumbnail or None per place, or a DatabaseError saying what is wrong."""
    if thumbnails is None:
        return [None] * count
    rows = list(thumbnails)
    if len(rows) != count:
        msg = f'add: got {count} places but {len(rows)} thumbnail entries'
        raise DatabaseError(msg)
    checked: list[np.ndarray | None] = []
    for row in rows:
        if row is None:
            checked.append(None)
            continue
        values = np.asarray(row, dtype=np.float32).reshape(-1)
        if values.size != THUMBNAIL_DIM or not np.isfinite(values).all():
            msg = (f'add: a thumbnail must hold {THUMBNAIL_DIM} finite values (fe_fusion_vpr_ros.matching.'
                   f'sad_thumbnail), got shape {np.shape(row)}')
            raise DatabaseError(msg)
        checked.append(values.copy())
    return checked
