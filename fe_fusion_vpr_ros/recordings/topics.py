"""Which topics of a recording carry images, events and positions.

A topic given by the user must exist and have a fitting type; a role left open is found
by message type, and a role with several candidates is an error that names them and the
flag that picks one, so a tool never guesses between two cameras.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from fe_fusion_vpr_ros.recordings.errors import RecordingError
from msg_adapters import POSITION_MESSAGE_TYPES
from msg_adapters.events import EVENT_MESSAGE_FORMATS

__all__ = ['IMAGE_MESSAGE_TYPES', 'RecordingTopics', 'find_topics', 'pick_topic']

IMAGE_MESSAGE_TYPES: tuple[str, ...] = ('sensor_msgs/msg/CompressedImage', 'sensor_msgs/msg/Image')
_ROLES = {  # role -> (accepted types, flag)
    'image': (IMAGE_MESSAGE_TYPES, '--image-topic'),
    'events': (tuple(sorted(EVENT_MESSAGE_FORMATS)), '--event-topic'),
    'position': (tuple(sorted(POSITION_MESSAGE_TYPES)), '--position-topic'),
}


@dataclass(frozen=True)
class RecordingTopics:
    """The topics of one recording's roles, and their message types (position: None = none)."""

    image: str
    image_type: str
    events: str
    events_type: str
    position: str | None = None
    position_type: str | None = None


def pick_topic(bag: Path, available: Mapping[str, str], role: str, wanted: str | None, *,
               required: bool) -> str | None:
    """The topic of one role (``image``, ``events``, ``position``): ``wanted`` checked, or the one of a fitting type."""
    types, flag = _ROLES[role]
    listing = ', '.join(f'{name} ({kind})' for name, kind in sorted(available.items())) or 'none'
    if wanted is not None:
        if wanted not in available:
            msg = f'bag {bag}: no {role} topic {wanted!r}; topics in the bag: {listing}'
            raise RecordingError(msg)
        if available[wanted] not in types:
            msg = f'bag {bag}: topic {wanted} has type {available[wanted]}, expected one of {", ".join(types)}'
            raise RecordingError(msg)
        return wanted
    found = sorted(name for name, kind in available.items() if kind in types)
    if len(found) > 1:
        msg = f'bag {bag}: several {role} topics ({", ".join(found)}); choose one with {flag}'
        raise RecordingError(msg)
    if not found and required:
        msg = f'bag {bag}: no {role} topic (types {", ".join(types)}); topics in the bag: {listing}'
        raise RecordingError(msg)
    return found[0] if found else None


def find_topics(bag: Path, available: Mapping[str, str], *, image: str | None = None, events: str | None = None,
                position: str | None = None, use_position_topic: bool = True) -> RecordingTopics:
    """The roles of ``available`` (topic -> type); ``use_position_topic`` False ignores position topics."""
    image_topic = pick_topic(bag, available, 'image', image, required=True)
    event_topic = pick_topic(bag, available, 'events', events, required=True)
    position_topic = (pick_topic(bag, available, 'position', position, required=False)
                      if use_position_topic or position else None)
    return RecordingTopics(image_topic, available[image_topic], event_topic, available[event_topic],
                           position_topic, available[position_topic] if position_topic else None)
