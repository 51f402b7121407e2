"""Keyframes -> network inputs -> descriptors and verification features: one describer for node and tools.

The live pipeline (one keyframe at a time) and the offline tools (``build-map``,
``evaluate``, ``train``'s sample cache; in batches) describe a keyframe the same way, so
a map built offline holds the descriptors the node would compute:

- :class:`NetworkInputs`: sensor-size frames to network inputs with the one preprocessor
  (:class:`~fe_fusion_vpr_ros.preprocess.InputPreprocessor`), kept for the last image size
  and rebuilt only when the size changes (a camera's resolution change, a bag of another
  camera);
- :class:`KeyframeDescriber`: those inputs through the network, and the keyframe's
  geometric-verification features with the one small-frame policy: a keyframe whose
  features cannot be extracted (a frame smaller than ORB's patch, 64 px, or one with
  nothing to detect) is still described and searched, only without features. The caller
  counts it (the node's ``failed_feature_extractions``, ``build-map``'s summary line); it is
  never fatal, so the node and the offline tools accept the same recordings; and, when
  asked, its SAD-baseline thumbnail (:func:`~fe_fusion_vpr_ros.matching.sad_thumbnail`),
  so the pixel baseline is scored on the very keyframes the network sees.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from fe_fusion_vpr_ros.matching import sad_thumbnail
from fe_fusion_vpr_ros.network import DescriptorExtractor, ModelConfig
from fe_fusion_vpr_ros.pipeline.keyframes import Keyframe
from fe_fusion_vpr_ros.preprocess import InputPreprocessor
from fe_fusion_vpr_ros.verification import PlaceFeatures, VerificationError, extract_features

__all__ = ['KeyframeDescriber', 'NetworkInputs', 'network_inputs']


class NetworkInputs:
    """(frame input, event input) of a keyframe for one model; see the module docstring."""

    def __init__(self, model: ModelConfig) -> None:
        self.model = model
        self._preprocessor: InputPreprocessor | None = None

    def __call__(self, keyframe: Keyframe) -> tuple[np.ndarray, np.ndarray]:
        """The (1, h, w) frame and (2, h, w) event inputs of ``keyframe``, at the model's input size."""
        height, width = keyframe.gray.shape
        geometry = self._preprocessor.geometry if self._preprocessor else None
        if geometry is None or (geometry.sensor_height, geometry.sensor_width) != (height, width):
            self._preprocessor = InputPreprocessor.for_model(self.model, sensor_height=height, sensor_width=width)
        return self._preprocessor.frame(keyframe.gray), self._preprocessor.events(keyframe.event_frame.counts)


def network_inputs(keyframes: Iterable[Keyframe], model: ModelConfig,
                   ) -> Iterator[tuple[Keyframe, np.ndarray, np.ndarray]]:
    """(keyframe, frame input, event input) for each keyframe, preprocessed for the ``model`` config."""
    inputs = NetworkInputs(model)
    for keyframe in keyframes:
        yield keyframe, *inputs(keyframe)


class KeyframeDescriber:
    """A keyframe's descriptor (one, or a sequence in batches) and its verification features."""

    def __init__(self, extractor: DescriptorExtractor) -> None:
        self.extractor = extractor
        self._inputs = NetworkInputs(extractor.config)

    def inputs(self, keyframe: Keyframe) -> tuple[np.ndarray, np.ndarray]:
        """The network inputs of ``keyframe`` (:class:`NetworkInputs`)."""
        return self._inputs(keyframe)

    def descriptor(self, keyframe: Keyframe) -> np.ndarray:
        """(1, D) float32 L2-normalized descriptor of one keyframe (the live path)."""
        return self.extractor(*self.inputs(keyframe)).numpy()

    def descriptors(self, keyframes: Iterable[Keyframe], *, batch_size: int = 8,
                    progress: bool = False) -> np.ndarray:
        """(N, D) descriptors of ``keyframes`` (consumed once, in order), ``batch_size`` at a time.

        Batching changes only how many go through the network at once, not the inputs, so
        the rows equal :meth:`descriptor` of each keyframe (to float rounding).
        """
        pairs = (self.inputs(keyframe) for keyframe in keyframes)
        descriptors = self.extractor.describe_batches(pairs, batch_size=batch_size, progress=progress)
        return descriptors.reshape(-1, self.extractor.descriptor_dim)

    @staticmethod
    def features(keyframe: Keyframe) -> PlaceFeatures | None:
        """The keyframe's verification features, or None where they cannot be extracted (counted by the caller)."""
        try:
            return extract_features(keyframe.gray, keyframe.event_frame.counts)
        except VerificationError:  # e.g. a frame smaller than ORB's patch: described and searched, not verified
            return None

    @staticmethod
    def thumbnail(keyframe: Keyframe) -> np.ndarray:
        """The keyframe's (3072,) SAD-baseline thumbnail: its frame, 64 x 48, patch-normalised."""
        return sad_thumbnail(keyframe.gray).reshape(-1)
