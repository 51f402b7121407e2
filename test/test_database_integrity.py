"""Place database on disk: damaged, edited or mismatched files are refused, naming the file."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.atomic import CURRENT_POINTER
from fe_fusion_vpr_ros.database import (
    CorruptDatabaseError,
    DatabaseError,
    IncompatibleDatabaseError,
    IndexSpec,
    Place,
    PlaceDatabase,
)
from fe_fusion_vpr_ros.database.manifest import MANIFEST_NAME, Manifest, file_digest
from fe_fusion_vpr_ros.database.storage import INDEX_NAME, TABLE_NAME, TRAINED_NAME, read_manifest

FINGERPRINT = 'a1b2c3d4e5f60718'
DIMENSION = 32


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    rng = np.random.default_rng(5)
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT, 'hnsw')
    database.add(rng.standard_normal((300, DIMENSION)).astype(np.float32),
                 [Place(stamp_ns=i * 1000, sequence='morning') for i in range(300)])
    database.save(tmp_path / 'map')
    return tmp_path / 'map'


def _version(root: Path) -> Path:
    return root / (root / CURRENT_POINTER).read_text().strip()


def _load(root: Path, fingerprint: str | None = FINGERPRINT, dimension: int | None = DIMENSION):
    return PlaceDatabase.load(root, model_fingerprint=fingerprint, dimension=dimension)


def test_wrong_fingerprint_is_refused_naming_both(saved: Path) -> None:
    with pytest.raises(IncompatibleDatabaseError) as caught:
        _load(saved, fingerprint='ffffffffffffffff')
    message = str(caught.value)
    assert MANIFEST_NAME in message and FINGERPRINT in message and 'ffffffffffffffff' in message


def test_wrong_dimension_is_refused_naming_both(saved: Path) -> None:
    with pytest.raises(IncompatibleDatabaseError, match=r'holds 32-d descriptors.*expects dimension 4096'):
        _load(saved, dimension=4096)
    assert len(_load(saved, fingerprint=None, dimension=None)) == 300


@pytest.mark.parametrize('name', [INDEX_NAME, TABLE_NAME])
def test_truncated_file_is_detected(saved: Path, name: str) -> None:
    path = _version(saved) / name
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CorruptDatabaseError, match=rf'{name}: \d+ bytes, but the manifest records \d+'):
        _load(saved)


@pytest.mark.parametrize('name', [INDEX_NAME, TABLE_NAME])
def test_edited_byte_is_detected(saved: Path, name: str) -> None:
    path = _version(saved) / name
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptDatabaseError, match=rf'{name}: SHA-256 [0-9a-f]+, but the manifest records'):
        _load(saved)


def _edit_manifest(root: Path, field: str, value: object) -> Path:
    """Change one manifest field by hand, as a user with a text editor would."""
    path = _version(root) / MANIFEST_NAME
    content = json.loads(path.read_text())
    content[field] = value
    path.write_text(json.dumps(content))
    return path


def test_edited_manifest_is_detected(saved: Path) -> None:
    path = _edit_manifest(saved, 'place_count', 299)
    with pytest.raises(CorruptDatabaseError, match='manifest was edited'):
        _load(saved)
    path.write_text('{"format": ')
    with pytest.raises(CorruptDatabaseError, match='not valid JSON'):
        _load(saved)


def _reseal(root: Path) -> None:
    """Re-digest the manifest over the files as they are now, as a forger would after an edit."""
    version = _version(root)
    manifest = read_manifest(version)
    files = tuple(file_digest(version / d.name) for d in manifest.files)
    (version / MANIFEST_NAME).write_text(manifest.with_files(files).to_json())


def _edit_table_and_reseal(root: Path, statement: str) -> None:
    """Run one SQL statement on the saved place table, then re-digest the manifest (a forger's edit)."""
    import sqlite3

    with sqlite3.connect(_version(root) / TABLE_NAME) as connection:
        connection.execute(statement)
    connection.close()
    _reseal(root)


def _forge_index_and_reseal(root: Path, name: str, offset: int, fmt: str, value: int) -> None:
    """Overwrite one little-endian field of a FAISS file at ``offset``, then reseal."""
    path = _version(root) / name
    data = bytearray(path.read_bytes())
    struct.pack_into(fmt, data, offset, value)
    path.write_bytes(bytes(data))
    _reseal(root)


def test_count_disagreement_is_detected(saved: Path) -> None:
    """A consistent-looking manifest (re-digested) over a table with a row too few."""
    _edit_table_and_reseal(saved, 'DELETE FROM places WHERE id = 299')
    with pytest.raises(CorruptDatabaseError, match=r'index.faiss ntotal = 300.*places.sqlite rows = 299'):
        _load(saved)


@pytest.mark.parametrize(('value', 'shown'), [
    ('-1000000000', '-1000000000 (integer)'),  # a negative image stamp, as maps saved before 2026-12 could hold
    (str(2**32 * 10**9), f'{2**32 * 10**9} (integer)'),  # past the candidates cloud's uint32 seconds
    ("'noon'", "'noon' (text)"),  # (a numeric text would become an integer: the column's affinity)
    ('1e30', '1e+30 (real)'),
])
def test_a_stamp_no_place_can_have_is_refused_at_load(saved: Path, value: str, shown: str) -> None:
    """A resealed table (digests pass) with one bad stamp: refused at load, naming the file, field and place."""
    _edit_table_and_reseal(saved, f'UPDATE places SET stamp_ns = {value} WHERE id = 7')
    with pytest.raises(CorruptDatabaseError) as caught:
        _load(saved)
    message = str(caught.value)
    assert TABLE_NAME in message and '1 place(s) have a stamp_ns' in message
    assert f'first: place id 7, stamp_ns {shown}' in message


@pytest.fixture
def saved_with_positions(tmp_path: Path) -> Path:
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    database.add(np.random.default_rng(6).standard_normal((20, DIMENSION)).astype(np.float32),
                 [Place(stamp_ns=i, position=(i, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0), latitude=45.0,
                        longitude=7.0) for i in range(20)])
    database.save(tmp_path / 'map')
    return tmp_path / 'map'


@pytest.mark.parametrize(('assignment', 'reason'), [
    ("x = 'east'", "ValueError: could not convert string to float: 'east'"),  # the probe: every query failed
    ('y = NULL', 'TypeError'),  # a position without its y
    ('z = 9e999', 'Place.position: expected 3 finite numbers'),  # SQLite reads 9e999 as infinity
    ('qw = 0.5', 'Place.orientation: expected a unit quaternion'),
    ('latitude = 91.0', 'Place.latitude: expected a finite value within +-90.0'),
    ('longitude = NULL', 'latitude and longitude must be given together'),
])
def test_a_resealed_row_that_is_no_place_is_refused_at_load(saved_with_positions: Path, assignment: str,
                                                             reason: str) -> None:
    _edit_table_and_reseal(saved_with_positions, f'UPDATE places SET {assignment} WHERE id = 13')
    with pytest.raises(CorruptDatabaseError) as caught:
        _load(saved_with_positions)
    message = str(caught.value)
    assert f'{TABLE_NAME}: place id 13 is not a valid place' in message and reason in message


# A FAISS index file: fourcc, d (int32), ntotal (int64), two int64 dummies, is_trained (1 byte),
# metric (int32): 37 bytes; then an IndexFlat's codes (uint64 count of floats, data), or an
# HNSW graph's vectors (uint64 count, data: assign_probas doubles, cum_nneighbor ints, levels ...).
_NTOTAL_AT, _FIRST_VECTOR_AT = 8, 37
_128_GIB = 128 << 30


@pytest.mark.parametrize(('name', 'places'), [(INDEX_NAME, 300), (TRAINED_NAME, 0)])
def test_an_index_header_claiming_absurd_places_is_refused_before_faiss_reads_it(saved: Path, name: str,
                                                                                 places: int) -> None:
    _forge_index_and_reseal(saved, name, _NTOTAL_AT, '<q', _128_GIB // (4 * DIMENSION))
    with pytest.raises(CorruptDatabaseError) as caught:
        _load(saved)
    message = str(caught.value)
    assert f'{name}: its header claims {_128_GIB // (4 * DIMENSION)} vectors of dimension {DIMENSION}' in message
    assert f'records {places} of dimension {DIMENSION}' in message and 'refused before FAISS reads it' in message


def _hnsw_levels_size_at(path: Path) -> int:
    """Where an HNSW file's ``levels`` count lies: after assign_probas (doubles) and cum_nneighbor (int32)."""
    data = path.read_bytes()
    offset = _FIRST_VECTOR_AT
    for item_size in (8, 4):
        count = struct.unpack_from('<Q', data, offset)[0]
        offset += 8 + count * item_size
    return offset


def _pq_centroids_size_at(path: Path) -> int:
    """Where an IVFPQ file's PQ centroids count (2^8 x dimension floats) first appears."""
    return path.read_bytes().index(struct.pack('<Q', 256 * DIMENSION))


@pytest.mark.parametrize('index_type', ['exact', 'hnsw', 'ivfpq'])
def test_a_vector_claiming_128_gib_is_refused_before_it_is_allocated(tmp_path: Path, index_type: str) -> None:
    """Digests resealed, header honest, one vector size forged: refused, never allocated (this is a 23 GiB box)."""
    rng = np.random.default_rng(7)
    spec = IndexSpec('ivfpq', {'nlist': 4, 'pq_m': 4}) if index_type == 'ivfpq' else index_type
    training = rng.standard_normal((300, DIMENSION)).astype(np.float32) if index_type == 'ivfpq' else None
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT, spec, training_descriptors=training)
    database.add(rng.standard_normal((50, DIMENSION)).astype(np.float32), [Place(stamp_ns=i) for i in range(50)])
    database.save(tmp_path / 'map')
    index_path = _version(tmp_path / 'map') / INDEX_NAME
    # The flat codes (floats), the graph's per-place levels (int32), the PQ centroids (floats).
    at = {'exact': lambda _: _FIRST_VECTOR_AT, 'hnsw': _hnsw_levels_size_at, 'ivfpq': _pq_centroids_size_at}
    _forge_index_and_reseal(tmp_path / 'map', INDEX_NAME, at[index_type](index_path), '<Q', _128_GIB // 4)
    with pytest.raises(CorruptDatabaseError) as caught:
        _load(tmp_path / 'map')
    message = str(caught.value)
    assert f"{index_path}: a FAISS vector in it claims more than the file's {index_path.stat().st_size} bytes" in \
        message and 'refused before allocating it' in message


def test_places_that_pass_the_row_checks_still_load(saved_with_positions: Path) -> None:
    assert _load(saved_with_positions).places([19])[0].position == (19.0, 0.0, 0.0)


@pytest.mark.parametrize('stamp_ns', [-1, 2**32 * 10**9])
def test_a_place_cannot_be_made_with_a_stamp_before_the_epoch_or_past_uint32_seconds(stamp_ns: int) -> None:
    with pytest.raises(DatabaseError, match=rf'Place.stamp_ns: expected nanoseconds since the Unix epoch.* {stamp_ns}'):
        Place(stamp_ns=stamp_ns)


def test_missing_pieces_are_reported(saved: Path, tmp_path: Path) -> None:
    (_version(saved) / TABLE_NAME).unlink()
    with pytest.raises(CorruptDatabaseError, match=r'places\.sqlite: missing'):
        _load(saved)
    (saved / CURRENT_POINTER).write_text('v000009-deadbeef\n')
    with pytest.raises(CorruptDatabaseError, match='names version'):
        _load(saved)
    with pytest.raises(DatabaseError, match='not a directory'):
        _load(tmp_path / 'nowhere')


def test_newer_format_version_is_refused(saved: Path) -> None:
    _edit_manifest(saved, 'format_version', 99)
    with pytest.raises(IncompatibleDatabaseError, match='format_version is 99'):
        _load(saved)


def test_save_never_writes_into_unrelated_directory(tmp_path: Path) -> None:
    target = tmp_path / 'photos'
    target.mkdir()
    (target / 'holiday.jpg').write_bytes(b'\xff\xd8')
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    with pytest.raises(DatabaseError, match='refusing to save'):
        database.save(target)
    assert sorted(p.name for p in target.iterdir()) == ['holiday.jpg']  # no .lock left behind either


def test_resave_keeps_one_version_and_manifest_api(saved: Path) -> None:
    database = _load(saved)
    database.add(np.ones((1, DIMENSION), np.float32), [Place(stamp_ns=10**9)])
    version = database.save(saved)
    versions = [p.name for p in saved.iterdir() if p.is_dir()]
    assert versions == [version.name]
    manifest = Manifest.from_json((version / MANIFEST_NAME).read_text(), source=version)
    assert manifest.place_count == 301 and manifest.index.kind == 'hnsw'
    shutil.rmtree(version)
    with pytest.raises(CorruptDatabaseError):
        _load(saved)


def test_directory_names_with_uri_characters(tmp_path: Path) -> None:
    """SQLite opens the table read-only through a URI: '#', '?' and spaces must not break it."""
    target = tmp_path / 'maps #2 ?rw'
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    database.add(np.ones((2, DIMENSION), np.float32), [Place(stamp_ns=1), Place(stamp_ns=2)])
    database.save(target)
    assert _load(target).places([1]) == [Place(stamp_ns=2)]
