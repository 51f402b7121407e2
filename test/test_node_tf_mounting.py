"""The camera mounting from tf2: looked up once per run, refused when it is no rotation, parameters otherwise.

tf2_ros is not installed here (PyPI wheels), so the buffer is a stand-in with the two
calls of ``tf2_ros.Buffer`` the node uses; the pipeline is the real one, and the mounting
it ends up with is checked against the transform that was served.
"""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace
from typing import Any

import pytest

from fe_fusion_vpr_ros.network import build_model, save_checkpoint
from fe_fusion_vpr_ros.node.tf_mounting import TfMounting, tf2_buffer
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, PipelineConfig
from fe_fusion_vpr_ros.verification.frames import OPTICAL_TO_BASE

TINY_MODEL = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}
pytestmark = pytest.mark.usefixtures('torch_threads_restored')


class _Buffer:
    """What tf2_ros.Buffer answers for one static transform, once it has 'arrived'."""

    def __init__(self, target: str, source: str, translation: tuple, rotation: tuple) -> None:
        self.frames, self.arrived, self.lookups = (target, source), False, 0
        x, y, z, qx, qy, qz, qw = (*translation, *rotation)
        self.transform = SimpleNamespace(transform=SimpleNamespace(
            translation=SimpleNamespace(x=x, y=y, z=z), rotation=SimpleNamespace(x=qx, y=qy, z=qz, w=qw)))

    def can_transform(self, target: str, source: str, _time: Any) -> bool:
        return self.arrived and (target, source) == self.frames

    def lookup_transform(self, target: str, source: str, _time: Any) -> Any:
        self.lookups += 1
        return self.transform


@pytest.fixture
def pipeline(tmp_path) -> LoopClosurePipeline:
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, build_model(TINY_MODEL, seed=0))
    return LoopClosurePipeline(PipelineConfig(checkpoint=str(checkpoint), optimization='eager', torch_threads=1))


def test_the_mounting_comes_from_tf_once_it_is_there_and_is_looked_up_once(pipeline: LoopClosurePipeline) -> None:
    # A camera 0.3 m ahead and 1.2 m up, pitched 10 degrees down: optical frame in base_link.
    pitch = math.radians(10.0)
    down = (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))
    x0, y0, z0, w0 = OPTICAL_TO_BASE
    x1, y1, z1, w1 = down  # down * OPTICAL_TO_BASE: pitch the forward-looking optical frame
    rotation = (w1 * x0 + x1 * w0 + y1 * z0 - z1 * y0, w1 * y0 - x1 * z0 + y1 * w0 + z1 * x0,
                w1 * z0 + x1 * y0 - y1 * x0 + z1 * w0, w1 * w0 - x1 * x0 - y1 * y0 - z1 * z0)
    buffer = _Buffer('base_link', 'dvs_optical', (0.3, 0.0, 1.2), rotation)
    mounting = TfMounting(pipeline, 'base_link', buffer, latest=object)
    assert mounting.startup_note()[0] == logging.INFO and mounting.state.startswith('parameters until tf')
    assert mounting.image_frame('dvs_optical') is None and not mounting.resolved  # not on /tf_static yet
    assert pipeline.config.camera_to_base.is_default
    buffer.arrived = True
    level, text = mounting.image_frame('dvs_optical')
    assert level == logging.INFO and 'base_link <- dvs_optical' in text and mounting.resolved
    assert mounting.state == 'tf (base_link <- dvs_optical)'
    assert pipeline.config.camera_to_base.translation == (0.3, 0.0, 1.2)
    assert pipeline.config.camera_to_base.rotation == pytest.approx(rotation)
    assert mounting.image_frame('dvs_optical') is None and buffer.lookups == 1  # static: once


def test_a_transform_that_is_no_rotation_is_refused_and_the_parameters_hold(pipeline: LoopClosurePipeline) -> None:
    buffer = _Buffer('base_link', 'cam', (0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.1))  # norm 0.87
    buffer.arrived = True
    mounting = TfMounting(pipeline, 'base_link', buffer, latest=object)
    level, text = mounting.image_frame('cam')
    assert level == logging.ERROR and 'not a rotation quaternion' in text and mounting.resolved
    assert pipeline.config.camera_to_base.is_default and mounting.state.startswith('parameters (tf base_link <- cam')
    nan = _Buffer('base_link', 'cam', (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    nan.arrived = True
    level, text = TfMounting(pipeline, 'base_link', nan, latest=object).image_frame('cam')
    assert level == logging.ERROR and 'transform.translation.x' in text


def test_without_tf2_or_without_a_frame_id_the_parameters_give_the_mounting(pipeline: LoopClosurePipeline) -> None:
    assert tf2_buffer(SimpleNamespace()) is None  # PyPI wheels: no tf2_ros
    absent = TfMounting(pipeline, 'base_link', None, latest=object)
    level, text = absent.startup_note()
    assert level == logging.WARNING and 'tf2_ros cannot be imported' in text
    assert absent.image_frame('cam') is None and 'tf2_ros is not importable' in absent.state
    assert TfMounting(pipeline, '', None, latest=object).startup_note() is None
    unnamed = TfMounting(pipeline, 'base_link', _Buffer('base_link', 'cam', (0, 0, 0), (0, 0, 0, 1)), latest=object)
    level, text = unnamed.image_frame('')
    assert level == logging.WARNING and 'no header.frame_id' in text and unnamed.resolved
