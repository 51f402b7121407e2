"""Bag I/O built on rosbags: message types for event cameras, readers and writers."""

from __future__ import annotations

from fe_fusion_vpr_ros.bag.msg_types import EVENT_MSG_DEFINITIONS, make_typestore
from fe_fusion_vpr_ros.bag.reader import BagMessage, BagReader

__all__ = ['EVENT_MSG_DEFINITIONS', 'BagMessage', 'BagReader', 'make_typestore']
