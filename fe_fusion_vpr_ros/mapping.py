"""From recordings to place descriptors (ROS-free).

:func:`describe_samples` runs the network over place samples streamed from a bag
(:func:`fe_fusion_vpr_ros.bag.samples.iter_bag_samples`), through the one preprocessor
that maps sensor frames to network input, in batches; :func:`describe_bag` does both and
returns descriptors with the metadata a :class:`~fe_fusion_vpr_ros.database.Place` row
needs, ready for :meth:`PlaceDatabase.add <fe_fusion_vpr_ros.database.PlaceDatabase.add>`. Nothing is held
per frame beyond the current batch, so a long bag costs memory only for its descriptors.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.bag.samples import BagSample, SampleTopics, iter_bag_samples
from fe_fusion_vpr_ros.database import Place
from fe_fusion_vpr_ros.network import DescriptorExtractor
from fe_fusion_vpr_ros.preprocess import InputPreprocessor

__all__ = ['DescribedPlaces', 'describe_bag', 'describe_samples', 'network_inputs']


@dataclass(frozen=True)
class DescribedPlaces:
    """Descriptors of a sequence of places and their metadata, row for row."""

    descriptors: np.ndarray  # (N, D) float32, L2-normalized
    places: tuple[Place, ...]

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) metric positions; NaN rows where a place has no ground truth."""
        return np.array([p.position if p.position is not None else (np.nan,) * 3 for p in self.places],
                        dtype=np.float64).reshape(-1, 3)

    @property
    def stamps_ns(self) -> np.ndarray:
        return np.array([p.stamp_ns for p in self.places], dtype=np.int64)


def network_inputs(samples: Iterable[BagSample], extractor: DescriptorExtractor,
                   ) -> Iterator[tuple[BagSample, np.ndarray, np.ndarray]]:
    """(sample, frame input, event input) for each sample, preprocessed for the model."""
    preprocessor: InputPreprocessor | None = None
    for sample in samples:
        if preprocessor is None:
            height, width = sample.gray.shape
            preprocessor = InputPreprocessor.for_model(extractor.config, sensor_height=height, sensor_width=width)
        yield sample, preprocessor.frame(sample.gray), preprocessor.events(sample.event_frame.counts)


def describe_samples(samples: Iterable[BagSample], extractor: DescriptorExtractor, *, sequence: str | None = None,
                     batch_size: int = 8, progress: bool = False) -> DescribedPlaces:
    """Descriptors and Place metadata of ``samples`` (consumed once, in order)."""
    places: list[Place] = []

    def pairs() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for sample, frame, events in network_inputs(samples, extractor):
            places.append(Place(stamp_ns=sample.stamp_ns, source_bag=str(sample.bag), topic=sample.topic,
                                sequence=sequence, position=sample.position, orientation=sample.orientation))
            yield frame, events

    descriptors = extractor.describe_batches(pairs(), batch_size=batch_size, progress=progress)
    return DescribedPlaces(descriptors=descriptors, places=tuple(places))


def describe_bag(bag: str | os.PathLike[str], extractor: DescriptorExtractor, *,
                 topics: SampleTopics | None = None, min_spacing_m: float = 0.0, window_mode: str = 'interval',
                 sequence: str | None = None, batch_size: int = 8, progress: bool = False) -> DescribedPlaces:
    """Stream one bag into descriptors (one place per ``min_spacing_m`` metres when > 0)."""
    samples = iter_bag_samples(bag, topics, window_mode=window_mode, min_spacing_m=min_spacing_m)
    return describe_samples(samples, extractor, sequence=sequence or Path(bag).name, batch_size=batch_size,
                            progress=progress)
