"""Which frame a loaded map's positions are in, for this session: the rule for frames of another session.

A map records the frame of its positions (``PlaceDatabase.reference_frame['frame_id']``).
Some frames outlive a session: ``map``, ``earth`` (REP 105) and ``enu`` (this package's
local east-north-up frame, anchored by the map's ``enu_origin``): the same name means the
same origin in every later session. Others do not: an odometry frame such as ``odom``
starts where that session's odometry started, so a map saved in it holds positions in an
*earlier* session's ``odom``, which is not this session's ``odom``. The rule:

- a slam run that records a session frame also records its session (``session``), so a
  later run can tell whose frame it was;
- localize mode serves such a map's positions under ``<frame>@<session>`` (the map
  directory's name when the map records no session): a name no live frame has, so a
  consumer never transforms them with this session's ``odom``;
- continuing a slam map recorded in a session frame is refused: the new places would be
  in this session's ``odom`` and the old ones in another's, under one name;
- a map built offline from bags positioned by a pose topic records that topic's frame, with
  the bags' names as the session when it is a session frame; bags whose poses name two
  frames, or appended to a map in another frame, are refused (:func:`built_frame`).

``persistent_frames`` (a setting) lists the frames that outlive a session; a frame whose
origin truly persists (odometry reset to a surveyed origin at every start) can be added.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fe_fusion_vpr_ros.pipeline.errors import PipelineError

__all__ = ['DEFAULT_PERSISTENT_FRAMES', 'built_frame', 'parse_frames', 'served_frame']

#: ``persistent_frames``' default: frames whose origin is the same in every session.
DEFAULT_PERSISTENT_FRAMES = 'map,earth,enu'


def parse_frames(text: str) -> frozenset[str]:
    """The frame names of a comma-separated setting (blanks around names ignored, empty names dropped)."""
    return frozenset(name.strip() for name in text.split(',') if name.strip())


def served_frame(reference_frame: Mapping[str, Any], *, persistent: frozenset[str], map_mode: str,
                 map_path: str) -> str | None:
    """The name this session gives a loaded map's positions (None: the map records no frame).

    ``reference_frame`` is the loaded map's; a session frame is served renamed in localize
    mode and refused in slam mode (:class:`PipelineError` naming ``persistent_frames``); see
    the module docstring for why.
    """
    frame = reference_frame.get('frame_id')
    if not frame or frame in persistent:
        return frame or None
    session = reference_frame.get('session') or Path(map_path).name or 'an earlier session'
    if map_mode == 'slam':
        msg = (f'map_path {map_path}: its positions are in {frame!r} of session {session}, an odometry frame '
               f'that does not outlive its session (persistent_frames: {", ".join(sorted(persistent))}); '
               'continuing it would add this session\'s odometry positions under the same name. Localize '
               f'against it (served as {frame}@{session}), start a new map, or add {frame!r} to '
               'persistent_frames if its origin truly is the same in every session')
        raise PipelineError(msg)
    return f'{frame}@{session}'


def built_frame(previous: Mapping[str, Any], position_frames: Mapping[str, str], *,
                persistent: frozenset[str]) -> dict[str, Any]:
    """What a map built from bags records as its frame (``frame_id``, and ``session`` for a session frame).

    ``previous`` is the map's ``reference_frame`` before (``{}`` for a new map);
    ``position_frames`` maps each bag to the ``header.frame_id`` of its pose topic (``''``:
    no pose topic, or poses without a name). A frame differing between bags, or from the
    map appended to, is refused with :class:`PipelineError`: one name would cover two frames.
    """
    named = {bag: frame for bag, frame in position_frames.items() if frame}
    frames = sorted(set(named.values()))
    before = previous.get('frame_id')
    if len(frames) > 1 or (frames and before and frames[0] != before):
        listed = ', '.join(f'{Path(bag).name}: {frame!r}' for bag, frame in named.items())
        msg = (f'the positions of these bags are in different frames ({listed}'
               + (f'; the map appended to: {before!r}' if before else '') + '): one map holds one frame')
        raise PipelineError(msg)
    if not frames:
        return {key: previous[key] for key in ('frame_id', 'session') if key in previous} or {'frame_id': 'map'}
    if frames[0] in persistent:
        return {'frame_id': frames[0]}
    sessions = [previous['session']] if previous.get('session') else []
    sessions += [Path(bag).name for bag in named]
    return {'frame_id': frames[0], 'session': '+'.join(sessions)}
