"""``vpr_node``: subscribes to camera frames (and later events), answers loop closures.

The node only wires ROS to the core: every conversion and decision happens in functions a
test can call without DDS. A bad message is logged, counted and skipped; the node keeps
running.
"""

from __future__ import annotations

from collections.abc import Sequence

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from fe_fusion_vpr_ros.errors import RECOVERABLE_ERRORS
from msg_adapters import message_to_gray

__all__ = ['VprNode', 'main']


class VprNode(Node):
    """Place-recognition node; see the package README for topics and parameters."""

    def __init__(self) -> None:
        super().__init__('vpr_node')
        self.declare_parameter('image_topic', '/dvs/image_raw')
        self.declare_parameter('event_topic', '/dvs/events')
        self.add_on_set_parameters_callback(self._refuse_topic_changes)
        self.frames_received = 0
        self.frames_rejected = 0
        image_topic = self.get_parameter('image_topic').get_parameter_value().string_value
        self._image_subscription = self.create_subscription(
            Image, image_topic, self._on_image, qos_profile_sensor_data)
        self.get_logger().info(f'vpr_node ready: frames on {image_topic}')

    def _refuse_topic_changes(self, parameters: Sequence) -> SetParametersResult:
        # Topics are wired once in __init__; changing them later would silently do nothing.
        for parameter in parameters:
            if parameter.name in {'image_topic', 'event_topic'}:
                return SetParametersResult(successful=False, reason=f'{parameter.name} is read-only')
        return SetParametersResult(successful=True)

    def _on_image(self, msg: Image) -> None:
        try:
            message_to_gray(msg)
        except RECOVERABLE_ERRORS as err:
            self.frames_rejected += 1
            self.get_logger().warning(f'skipped frame {self.frames_rejected} rejected so far: {err}')
            return
        self.frames_received += 1


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run fe_fusion_vpr_ros vpr_node``."""
    # Jazzy's rclpy.init() is not a context manager yet (it is from Kilted on).
    rclpy.init(args=args)
    try:
        node = VprNode()
        try:
            rclpy.spin(node)
        finally:
            node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGTERM is the normal way to stop a node
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
