"""Keyframes -> place descriptors and :class:`~fe_fusion_vpr_ros.database.Place` rows, in batches.

Keyframes are described by the live pipeline's own
:class:`~fe_fusion_vpr_ros.pipeline.KeyframeDescriber` (the same network inputs, and
the same small-frame policy for verification features: a keyframe too small for them
becomes a place without features, counted in :attr:`DescribedPlaces.without_features`);
batching only changes how many go through the network at once. Nothing is held per frame
beyond the current batch, so a long bag costs memory only for its descriptors (and, with
``features=True``, each place's geometric-verification features, about 50 KiB per place;
with ``thumbnails=True``, its SAD-baseline thumbnail, 12 KiB per place).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from fe_fusion_vpr_ros.database import Place
from fe_fusion_vpr_ros.matching import THUMBNAIL_DIM
from fe_fusion_vpr_ros.network import DescriptorExtractor
from fe_fusion_vpr_ros.pipeline import Keyframe, KeyframeDescriber
from fe_fusion_vpr_ros.positions import LocalEnuFrame
from fe_fusion_vpr_ros.verification import PlaceFeatures

__all__ = ['DescribedPlaces', 'describe_keyframes']


@dataclass(frozen=True)
class DescribedPlaces:
    """Descriptors of a sequence of places and their metadata, row for row."""

    descriptors: np.ndarray  # (N, D) float32, L2-normalized
    places: tuple[Place, ...]
    #: Verification features, row for row; empty when they were not extracted.
    features: tuple[PlaceFeatures | None, ...] = field(default=())
    #: (N, 3072) SAD-baseline thumbnails, row for row; None when they were not made.
    thumbnails: np.ndarray | None = None

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) metric positions; NaN rows where a place has no position."""
        return np.array([p.position if p.position is not None else (np.nan,) * 3 for p in self.places],
                        dtype=np.float64).reshape(-1, 3)

    @property
    def stamps_ns(self) -> np.ndarray:
        return np.array([p.stamp_ns for p in self.places], dtype=np.int64)

    @property
    def without_features(self) -> int:
        """Places whose features were asked for but could not be extracted (e.g. frames under 64 px)."""
        return sum(item is None for item in self.features)


def describe_keyframes(keyframes: Iterable[Keyframe], extractor: DescriptorExtractor, *, source_bag: str | None = None,
                       topic: str | None = None, sequence: str | None = None, frame: LocalEnuFrame | None = None,
                       batch_size: int = 8, progress: bool = False, features: bool = False,
                       thumbnails: bool = False) -> DescribedPlaces:
    """Descriptors and Place rows of ``keyframes`` (consumed once, in order).

    With ``frame`` (the map's ENU origin) each place also gets its latitude, longitude and
    altitude; with ``features``, its verification features (:meth:`KeyframeDescriber.features`:
    None for a keyframe too small for them, as in the node); with ``thumbnails``, its SAD
    thumbnail (:meth:`KeyframeDescriber.thumbnail`).
    """
    describer = KeyframeDescriber(extractor)
    places: list[Place] = []
    place_features: list[PlaceFeatures | None] = []
    place_thumbnails: list[np.ndarray] = []

    def described() -> Iterator[Keyframe]:
        for keyframe in keyframes:
            geodetic = (None,) * 3
            if frame is not None and keyframe.position is not None:
                geodetic = tuple(float(v[0]) for v in frame.to_geodetic(np.asarray([keyframe.position])))
            places.append(Place(stamp_ns=keyframe.stamp_ns, source_bag=source_bag, topic=topic, sequence=sequence,
                                position=keyframe.position, orientation=keyframe.orientation,
                                latitude=geodetic[0], longitude=geodetic[1], altitude=geodetic[2]))
            if features:
                place_features.append(describer.features(keyframe))
            if thumbnails:
                place_thumbnails.append(describer.thumbnail(keyframe))
            yield keyframe

    descriptors = describer.descriptors(described(), batch_size=batch_size, progress=progress)
    return DescribedPlaces(descriptors=descriptors, places=tuple(places), features=tuple(place_features),
                           thumbnails=_stacked(place_thumbnails) if thumbnails else None)


def _stacked(rows: list[np.ndarray]) -> np.ndarray:
    return np.stack(rows) if rows else np.zeros((0, THUMBNAIL_DIM), dtype=np.float32)
