"""fe_fusion_vpr_ros: frame + event fusion visual place recognition (FE-Fusion-VPR).

The ROS-free core: event frames, the FE-Fusion network, the place database, training,
evaluation and bag tools. Nothing here imports rclpy except :mod:`fe_fusion_vpr_ros.node` and
the demo wing on top (:mod:`fe_fusion_vpr_ros.demo`).
"""

from __future__ import annotations

from fe_fusion_vpr_ros.errors import ConfigError, FeFusionVprError

__all__ = ['ConfigError', 'FeFusionVprError', '__version__']

__version__ = '0.1.0'
