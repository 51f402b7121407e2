"""A real rclpy round trip: an Image published over DDS by another process, received here.

The publisher runs in a separate process so the message really crosses the middleware
(serialization, discovery, transport), then the received rclpy message goes through the
same adapter the node uses.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from sensor_msgs.msg import Image  # noqa: E402

from msg_adapters import image_to_array, message_to_gray  # noqa: E402

PUBLISHER = r'''
import sys, time
import numpy as np
import rclpy
from sensor_msgs.msg import Image
from msg_adapters import fill_image

rclpy.init()
node = rclpy.create_node('roundtrip_publisher')
publisher = node.create_publisher(Image, sys.argv[1], 10)
yy, xx = np.mgrid[0:260, 0:346]
pattern = ((xx * 3 + yy * 5) % 256).astype(np.uint8)
msg = fill_image(Image(), np.dstack([pattern, 255 - pattern, pattern // 2]), 'rgb8')
msg.header.frame_id = 'dvs'
deadline = time.monotonic() + 30.0
while time.monotonic() < deadline:
    publisher.publish(msg)
    rclpy.spin_once(node, timeout_sec=0.05)
'''


@pytest.mark.slow
def test_image_published_by_another_process_arrives_pixel_exact(ros_domain: int) -> None:
    topic = '/roundtrip/image'
    publisher = subprocess.Popen([sys.executable, '-c', PUBLISHER, topic])
    received: list[Image] = []
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('roundtrip_listener', context=context)
        node.create_subscription(Image, topic, received.append, 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 30.0
        while not received and time.monotonic() < deadline and publisher.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        publisher.kill()
        publisher.wait()
    assert received, 'no Image arrived over DDS within 30 s'
    msg = received[0]
    yy, xx = np.mgrid[0:260, 0:346]
    pattern = ((xx * 3 + yy * 5) % 256).astype(np.uint8)
    expected = np.dstack([pattern, 255 - pattern, pattern // 2])
    assert (msg.encoding, msg.width, msg.height, msg.header.frame_id) == ('rgb8', 346, 260, 'dvs')
    np.testing.assert_array_equal(image_to_array(msg), expected)
    assert message_to_gray(msg).shape == (260, 346)
