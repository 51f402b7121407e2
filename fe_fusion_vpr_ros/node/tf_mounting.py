"""The camera mounting from tf2, where ``tf2_ros`` can be imported (a system ROS install).

With ``base_frame`` set, :class:`TfMounting` looks up the transform from the image's
``header.frame_id`` to ``base_frame`` (the camera's optical frame in the robot's base
frame, as ``robot_state_publisher`` publishes it from the URDF on ``/tf_static``) at each
image until one is found, and hands it to the pipeline in place of the ``camera_to_base_*``
parameters; the mounting is static, so it is looked up once. The PyPI wheels this package
runs from have no ``tf2_ros``: then, and until a transform arrives, the parameters hold,
and :attr:`TfMounting.state` says which (``/diagnostics`` shows it).

The tf2 side is reached through a buffer object with ``can_transform`` and
``lookup_transform`` (``tf2_ros.Buffer``), so the logic runs in tests without tf2.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline
from msg_adapters import transform_message_to_rigid

__all__ = ['TfMounting', 'tf2_buffer']


def tf2_buffer(node: Any) -> tuple[Any, Any] | None:
    """A ``tf2_ros.Buffer`` and its ``TransformListener`` on ``node``; None when ``tf2_ros`` cannot be imported."""
    try:
        import tf2_ros
    except ImportError:
        return None
    buffer = tf2_ros.Buffer()
    return buffer, tf2_ros.TransformListener(buffer, node)


class TfMounting:
    """Looks up the camera mounting once from a tf2 buffer; see the module docstring."""

    def __init__(self, pipeline: LoopClosurePipeline, base_frame: str, buffer: Any | None,
                 latest: Callable[[], Any]) -> None:
        """``buffer``: a tf2 buffer (None: tf2_ros is not importable); ``latest()``: the time "latest available"."""
        self.pipeline = pipeline
        self.base_frame = base_frame
        self.buffer = buffer
        self._latest = latest
        self.resolved = False
        if not base_frame:
            self.state = 'parameters'
        elif buffer is None:
            self.state = f'parameters (base_frame {base_frame!r} set, but tf2_ros is not importable)'
        else:
            self.state = f'parameters until tf gives {base_frame} <- the image frame'

    def startup_note(self) -> tuple[int, str] | None:
        """What start-up says of the mounting's source, when ``base_frame`` is set."""
        if not self.base_frame:
            return None
        if self.buffer is None:
            return (logging.WARNING, f'base_frame {self.base_frame!r}: tf2_ros cannot be imported here (no system '
                                     'ROS install), so the camera_to_base_* parameters give the mounting')
        return (logging.INFO, f'camera_to_base: looked up from tf ({self.base_frame} <- the images\' frame_id) once '
                              'it is there; the camera_to_base_* parameters until then')

    def image_frame(self, frame_id: str) -> tuple[int, str] | None:
        """Called with each image's ``frame_id`` until resolved; a note when something changed (to log once)."""
        if self.resolved or self.buffer is None or not self.base_frame:
            return None
        if not frame_id:
            self.resolved = True  # nothing to look up, ever: say it once
            self.state = f'parameters (the images carry no frame_id to look up in {self.base_frame})'
            return (logging.WARNING, f'camera_to_base: the images carry no header.frame_id, so tf cannot give '
                                     f'the mounting in {self.base_frame}; the camera_to_base_* parameters hold')
        latest = self._latest()
        if not self.buffer.can_transform(self.base_frame, frame_id, latest):
            return None  # not yet on /tf_static: the next image asks again
        try:
            translation, rotation = transform_message_to_rigid(
                self.buffer.lookup_transform(self.base_frame, frame_id, latest))
            self.pipeline.set_camera_to_base(translation, rotation)
        except FeFusionVprError as err:  # a NaN in the message, or no rotation (ConfigError)
            self.resolved = True
            self.state = f'parameters (tf {self.base_frame} <- {frame_id} refused: {err})'
            return (logging.ERROR, f'camera_to_base from tf {self.base_frame} <- {frame_id} refused: {err}; the '
                                   'camera_to_base_* parameters hold')
        self.resolved = True
        self.state = f'tf ({self.base_frame} <- {frame_id})'
        values = ', '.join(f'{v:.4g}' for v in (*translation, *rotation))
        return (logging.INFO, f'camera_to_base from tf {self.base_frame} <- {frame_id}: (x, y, z, qx, qy, qz, qw) = '
                              f'({values})')
