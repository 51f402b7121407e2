"""The QoS of the node's sensor inputs, in a module light enough for publishers and benchmarks to import."""

from __future__ import annotations

from rclpy.qos import QoSProfile, qos_profile_sensor_data

__all__ = ['sensor_qos']


def sensor_qos(depth: int) -> QoSProfile:
    """Sensor-data QoS (best effort, volatile) with a queue deep enough for bursts."""
    profile = QoSProfile(depth=depth)
    profile.reliability, profile.durability = qos_profile_sensor_data.reliability, qos_profile_sensor_data.durability
    return profile
