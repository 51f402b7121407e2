"""Keyframes -> place descriptors and :class:`~fe_fusion_vpr_ros.database.Place` rows, in batches.

The network input of a keyframe is made by the one preprocessor that maps sensor frames
to network input (:class:`~fe_fusion_vpr_ros.preprocess.InputPreprocessor`), as in the
live pipeline; batching only changes how many go through the network at once. Nothing is
held per frame beyond the current batch, so a long bag costs memory only for its
descriptors (and, with ``features=True``, each place's geometric-verification features,
extracted as the live pipeline does, about 50 KiB per place).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from fe_fusion_vpr_ros.database import Place
from fe_fusion_vpr_ros.network import DescriptorExtractor, ModelConfig
from fe_fusion_vpr_ros.pipeline import Keyframe
from fe_fusion_vpr_ros.positions import LocalEnuFrame
from fe_fusion_vpr_ros.preprocess import InputPreprocessor
from fe_fusion_vpr_ros.verification import PlaceFeatures, extract_features

__all__ = ['DescribedPlaces', 'describe_keyframes', 'network_inputs']


@dataclass(frozen=True)
class DescribedPlaces:
    """Descriptors of a sequence of places and their metadata, row for row."""

    descriptors: np.ndarray  # (N, D) float32, L2-normalized
    places: tuple[Place, ...]
    #: Verification features, row for row; empty when they were not extracted.
    features: tuple[PlaceFeatures | None, ...] = field(default=())

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) metric positions; NaN rows where a place has no position."""
        return np.array([p.position if p.position is not None else (np.nan,) * 3 for p in self.places],
                        dtype=np.float64).reshape(-1, 3)

    @property
    def stamps_ns(self) -> np.ndarray:
        return np.array([p.stamp_ns for p in self.places], dtype=np.int64)


def network_inputs(keyframes: Iterable[Keyframe], model: ModelConfig,
                   ) -> Iterator[tuple[Keyframe, np.ndarray, np.ndarray]]:
    """(keyframe, frame input, event input) for each keyframe, preprocessed for the ``model`` config."""
    preprocessor: InputPreprocessor | None = None
    for keyframe in keyframes:
        height, width = keyframe.gray.shape
        geometry = preprocessor.geometry if preprocessor else None
        if geometry is None or (geometry.sensor_height, geometry.sensor_width) != (height, width):
            preprocessor = InputPreprocessor.for_model(model, sensor_height=height, sensor_width=width)
        yield keyframe, preprocessor.frame(keyframe.gray), preprocessor.events(keyframe.event_frame.counts)


def describe_keyframes(keyframes: Iterable[Keyframe], extractor: DescriptorExtractor, *, source_bag: str | None = None,
                       topic: str | None = None, sequence: str | None = None, frame: LocalEnuFrame | None = None,
                       batch_size: int = 8, progress: bool = False, features: bool = False) -> DescribedPlaces:
    """Descriptors and Place rows of ``keyframes`` (consumed once, in order).

    With ``frame`` (the map's ENU origin) each place also gets its latitude, longitude and
    altitude; with ``features``, its verification features (:func:`extract_features`).
    """
    places: list[Place] = []
    place_features: list[PlaceFeatures | None] = []

    def pairs() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for keyframe, frame_input, event_input in network_inputs(keyframes, extractor.config):
            geodetic = (None,) * 3
            if frame is not None and keyframe.position is not None:
                geodetic = tuple(float(v[0]) for v in frame.to_geodetic(np.asarray([keyframe.position])))
            places.append(Place(stamp_ns=keyframe.stamp_ns, source_bag=source_bag, topic=topic, sequence=sequence,
                                position=keyframe.position, orientation=keyframe.orientation,
                                latitude=geodetic[0], longitude=geodetic[1], altitude=geodetic[2]))
            if features:
                place_features.append(extract_features(keyframe.gray, keyframe.event_frame.counts))
            yield frame_input, event_input

    descriptors = extractor.describe_batches(pairs(), batch_size=batch_size, progress=progress)
    return DescribedPlaces(descriptors=descriptors.reshape(len(places), extractor.descriptor_dim), places=tuple(places),
                           features=tuple(place_features))
