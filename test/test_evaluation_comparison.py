"""Matchers compared on the same keyframes: the matrix path agrees with a real FAISS search."""

from __future__ import annotations

import numpy as np
import pytest

from fe_fusion_vpr_ros.database import Place, PlaceDatabase
from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.evaluation import compare_matchers, descriptor_differences, evaluate_retrieval


def _route(count: int, spacing: float = 4.0) -> np.ndarray:
    return np.stack([np.arange(count) * spacing, np.zeros(count), np.zeros(count)], axis=1)


def _normalised(values: np.ndarray) -> np.ndarray:
    return (values / np.linalg.norm(values, axis=1, keepdims=True)).astype(np.float32)


def test_single_frame_rows_equal_an_exact_faiss_search_and_sequences_fix_noisy_queries() -> None:
    rng = np.random.default_rng(0)
    places, dimension = 60, 32
    reference = _normalised(rng.normal(size=(places, dimension)))
    queries = _normalised(reference + rng.normal(scale=0.55, size=reference.shape))  # noisy revisits
    positions = _route(places)
    database = PlaceDatabase.create(dimension, '00112233445566aa')
    database.add(reference, [Place(stamp_ns=i, position=tuple(p)) for i, p in enumerate(positions)])
    searched = evaluate_retrieval(database, queries, positions, radius_m=2.0, ns=(1, 5))
    rows = compare_matchers({'fe_fusion': descriptor_differences(queries, database.descriptors())}, positions,
                            positions, sequence_lengths=(1, 5), radius_m=2.0, ns=(1, 5))
    single, sequence = rows
    assert single.label == 'fe_fusion' and sequence.label == 'fe_fusion + sequence 5'
    assert single.evaluation.recall == pytest.approx(searched.recall)
    assert single.evaluation.curve.f1_max == pytest.approx(searched.curve.f1_max)
    assert single.evaluation.recall[1] < 0.9
    assert sequence.evaluation.recall[1] > single.evaluation.recall[1]
    assert sequence.shorter_sequences == 4  # the first four queries have fewer predecessors
    assert sequence.summary()['sequence_length'] == 5


def test_a_difference_matrix_of_the_wrong_shape_names_the_matcher() -> None:
    with pytest.raises(FeFusionVprError, match=r'sad: the difference matrix is \(3, 4\)'):
        compare_matchers({'sad': np.zeros((3, 4))}, _route(5), _route(3))
