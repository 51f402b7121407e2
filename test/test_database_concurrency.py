"""One writer adding places while reader threads search, save and read metadata."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.database import IndexSpec, Place, PlaceDatabase, TemporalExclusion
from fe_fusion_vpr_ros.database.locking import ReadWriteLock
from fe_fusion_vpr_ros.testing.synthetic_routes import synthetic_route

FINGERPRINT = 'cafe0000cafe0000'
SECOND = 1_000_000_000


@pytest.mark.parametrize('spec', [IndexSpec('exact'), IndexSpec('hnsw', {'m': 16, 'ef_search': 32})],
                         ids=['exact', 'hnsw'])
def test_add_while_searching_from_threads(tmp_path: Path, spec: IndexSpec) -> None:
    route = synthetic_route(4000, 64, 100, seed=2)
    database = PlaceDatabase.create(64, FINGERPRINT, spec)
    batches = np.array_split(np.arange(4000), 80)
    errors: list[BaseException] = []
    searches = [0]
    done = threading.Event()

    def reader(seed: int) -> None:
        rng = np.random.default_rng(seed)
        try:
            while not done.is_set():
                rows = rng.integers(0, 100, size=4)
                stamps = route.query_places[rows] * SECOND
                size_before = len(database)
                results = database.search(route.query_descriptors[rows], 5, query_stamps_ns=stamps,
                                          exclusion=TemporalExclusion(window_ns=5 * SECOND))
                for result in results:
                    # Results only name places that exist, with their own stamps.
                    assert np.all(result.ids < len(database))
                    np.testing.assert_array_equal(result.stamps_ns, result.ids * SECOND)
                    if size_before >= 100:  # the 5 s window excludes at most 11 places
                        assert len(result.ids) == 5
                    if len(result.ids):
                        assert database.places(result.ids[:1])[0].stamp_ns == result.ids[0] * SECOND
                searches[0] += 1
        except BaseException as err:  # re-raised by the main thread
            errors.append(err)

    readers = [threading.Thread(target=reader, args=(seed,)) for seed in range(3)]
    for thread in readers:
        thread.start()
    saver_done = []

    for index, batch in enumerate(batches):
        database.add(route.map_descriptors[batch], [Place(stamp_ns=int(i) * SECOND) for i in batch])
        if index == 40:  # a save in the middle of the run, readers still going
            saver_done.append(database.save(tmp_path / 'map'))
    done.set()
    for thread in readers:
        thread.join(timeout=60)
    assert not errors, errors[0]
    assert searches[0] > 0
    assert len(database) == 4000
    # The concurrent build equals a sequential one.
    sequential = PlaceDatabase.create(64, FINGERPRINT, 'exact')
    sequential.add(route.map_descriptors, [Place(stamp_ns=i * SECOND) for i in range(4000)])
    expected = sequential.search(route.query_descriptors, 1)
    actual = database.search(route.query_descriptors, 1)
    agree = np.mean([e.ids[0] == a.ids[0] for e, a in zip(expected, actual, strict=True)])
    assert agree >= (1.0 if spec.kind == 'exact' else 0.95)
    saved = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=64)
    assert len(saved) == sum(len(b) for b in batches[:41])


def test_read_write_lock_excludes_writer_and_shares_readers() -> None:
    lock = ReadWriteLock()
    inside = []
    both_readers_in = threading.Barrier(2, timeout=10)

    def read(name: str) -> None:
        with lock.read():
            inside.append(name)
            both_readers_in.wait()  # deadlocks unless two readers hold the lock at once
            time.sleep(0.05)
            inside.append(f'{name} out')

    def write() -> None:
        with lock.write():
            inside.append('writer')

    readers = [threading.Thread(target=read, args=(n,)) for n in ('a', 'b')]
    for thread in readers:
        thread.start()
    while len(inside) < 2:
        time.sleep(0.001)
    writer = threading.Thread(target=write)
    writer.start()
    for thread in [*readers, writer]:
        thread.join(timeout=10)
    assert inside.index('writer') > max(inside.index('a out'), inside.index('b out'))


def test_load_while_saves_replace_versions(tmp_path: Path) -> None:
    """A loader racing a saver (which deletes retired versions) always gets a complete map."""
    rng = np.random.default_rng(9)
    database = PlaceDatabase.create(16, FINGERPRINT)
    database.add(rng.standard_normal((200, 16)).astype(np.float32), [Place(stamp_ns=i) for i in range(200)])
    target = tmp_path / 'map'
    database.save(target)
    done = threading.Event()
    errors: list[BaseException] = []

    def save_repeatedly() -> None:
        try:
            for i in range(40):
                database.add(rng.standard_normal((1, 16)).astype(np.float32), [Place(stamp_ns=200 + i)])
                database.save(target)
        except BaseException as err:  # re-raised by the main thread
            errors.append(err)
        finally:
            done.set()

    saver = threading.Thread(target=save_repeatedly)
    saver.start()
    loads = 0
    while not done.is_set():
        loaded = PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=16)
        np.testing.assert_array_equal(loaded.stamps_ns, np.arange(len(loaded)))
        loads += 1
    saver.join(timeout=60)
    assert not errors, errors[0]
    assert loads > 0 and len(PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=16)) == 240
