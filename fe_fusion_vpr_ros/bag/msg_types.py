"""Event-camera message definitions that rosbags' built-in stores lack.

rosbags ships the standard ROS messages only; event-camera drivers publish their own
packages. The definitions below are the upstream ``.msg`` files (same field names, types
and order, so the wire layout is identical), registered into a rosbags typestore by
:func:`make_typestore`. ROS 1 and ROS 2 differ only in the time type of ``dvs_msgs`` and
``prophesee_event_msgs`` events, which rosbags maps from the ``time`` keyword.
"""

from __future__ import annotations

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

__all__ = ['EVENT_MSG_DEFINITIONS', 'make_typestore']

_EVENT_PACKET = """
std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
"""

_DVS_EVENT = """
uint16 x
uint16 y
time ts
bool polarity
"""

_EVENT_ARRAY = """
std_msgs/Header header
uint32 height
uint32 width
{event}[] events
"""

#: Message type name -> ``.msg`` text, for every event message the package reads.
#: ``event_array_msgs/msg/EventArray`` is the legacy name of ``EventPacket`` (same layout).
EVENT_MSG_DEFINITIONS: dict[str, str] = {
    'event_camera_msgs/msg/EventPacket': _EVENT_PACKET,
    'event_array_msgs/msg/EventArray': _EVENT_PACKET,
    'dvs_msgs/msg/Event': _DVS_EVENT,
    'dvs_msgs/msg/EventArray': _EVENT_ARRAY.format(event='dvs_msgs/Event'),
    'prophesee_event_msgs/msg/Event': _DVS_EVENT,
    'prophesee_event_msgs/msg/EventArray': _EVENT_ARRAY.format(event='prophesee_event_msgs/Event'),
}


def make_typestore(store: Stores = Stores.ROS2_JAZZY):  # rosbags' Typestore class is private
    """Return a rosbags typestore for ``store`` with the event message types registered.

    Use ``Stores.ROS2_JAZZY`` for ROS 2 bags and ``Stores.ROS1_NOETIC`` for ROS 1 bags.
    """
    typestore = get_typestore(store)
    types: dict = {}
    for name, text in EVENT_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    typestore.register(types)
    return typestore
