"""The live pipeline's health, ROS-free: one level, a one-line summary and every counter.

``vpr_node`` publishes it as its ``/diagnostics`` status; the offline tools and tests get
the same checks without DDS. :func:`assess_health` decides from plain data: the
pipeline's stats and stream counters, and what the caller counts itself
(:class:`CallerCounters`: keyframes its worker dropped, internal errors, DDS losses
(:class:`LostMessages`), worker restarts). :class:`HealthMonitor` keeps what a check needs from the previous one
(when each input last arrived, the input counts of the last check for the rates).

Levels (:class:`HealthLevel`): ERROR when the keyframe worker died (and was restarted);
WARN on any problem: an input silent for over ``stale_input_s``, rejected messages, failed queries,
messages lost (DDS, event sequence gaps, images discarded by event-stream restarts), an
untrained network, a CameraInfo verification cannot use, slam odometry in another frame than
the positions', internal errors; OK otherwise.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from fe_fusion_vpr_ros.pipeline.keyframes import PipelineStats
from fe_fusion_vpr_ros.pipeline.loop_closure import LoopClosurePipeline

__all__ = ['CallerCounters', 'Health', 'HealthLevel', 'HealthMonitor', 'LostMessages', 'assess_health']

#: No subscription loses this many messages between two message-lost events; Fast DDS now and
#: then reports a change near 2**31 (a sequence-number gap misread), which is no loss at all.
IMPLAUSIBLE_LOSS = 1 << 24


class HealthLevel(enum.IntEnum):
    """How well the pipeline runs (the values are ``diagnostic_msgs/DiagnosticStatus``'s levels)."""

    OK = 0
    WARN = 1
    ERROR = 2


class LostMessages:
    """Messages DDS reported lost, per input role; impossible reports are counted apart, not added."""

    def __init__(self, roles: Iterable[str]) -> None:
        self.lost = dict.fromkeys(roles, 0)
        self.ignored_reports = 0

    def report(self, role: str, total_count_change: int) -> None:
        """One message-lost event's ``total_count_change`` for ``role``'s subscription."""
        change = int(total_count_change)
        if change < 0 or change >= IMPLAUSIBLE_LOSS:
            self.ignored_reports += 1
            return
        self.lost[role] += change


@dataclass(frozen=True)
class CallerCounters:
    """What the caller of the pipeline counts itself, as plain numbers."""

    dropped_keyframes: int = 0  # replaced while waiting for the worker (NewestKeyframeWorker.dropped)
    internal_errors: int = 0  # exceptions that are not the package's (bugs), survived
    dds_lost: Mapping[str, int] = field(default_factory=dict)  # input role -> messages DDS reported lost
    dds_lost_reports_ignored: int = 0  # message-lost reports too large to be a loss (LostMessages)
    worker_restarts: int = 0
    worker_restarted: bool = False  # the worker died since the last check (and was restarted)
    results_before_frame: int = 0  # slam results not published: no odometry had named the frame yet


@dataclass(frozen=True)
class Health:
    """One check: the level, a summary (counts, then each problem) and every value, as text."""

    level: HealthLevel
    message: str
    values: dict[str, str]


def assess_health(stats: PipelineStats, stream_counters: Mapping[str, int], counters: CallerCounters, *,
                  ages_s: Mapping[str, float], rates_hz: Mapping[str, float], stale_input_s: float,
                  map_mode: str, untrained: bool, intrinsics_source: str, intrinsics_problem: str = '',
                  frame_conflict: str = '',
                  context: Mapping[str, str] | None = None, problems: Sequence[str] = ()) -> Health:
    """The health of one check; see the module docstring.

    ``ages_s``: seconds since each watched input last arrived (``inf``: never);
    ``rates_hz``: input rates, keyed by value name (``images_hz``); ``context``: values
    appended as they are (the node's topics); ``problems``: what the caller found wrong
    itself (the node: sim time without /clock), each a WARN; ``intrinsics_problem``: why the
    CameraInfo gives no calibration (:attr:`LoopClosurePipeline.intrinsics_problem`), a WARN
    that names the fallback, since poses silently stop coming otherwise; ``frame_conflict``:
    a slam run's odometry in another frame than its positions' name
    (:attr:`LoopClosurePipeline.frame_conflict`), a WARN.
    """
    values = {**dataclasses.asdict(stats), **stream_counters,
              'dropped_keyframes': counters.dropped_keyframes, 'internal_errors': counters.internal_errors,
              **{f'dds_lost_{role}': count for role, count in counters.dds_lost.items()},
              'dds_lost_reports_ignored': counters.dds_lost_reports_ignored,
              'worker_restarts': counters.worker_restarts, 'results_before_frame': counters.results_before_frame,
              **{f'{role}_age_s': f'{age:.2f}' for role, age in ages_s.items()},
              **{name: f'{rate:.1f}' for name, rate in rates_hz.items()},
              'map_mode': map_mode, 'untrained_network': untrained, 'verification_intrinsics': intrinsics_source,
              'verification_intrinsics_problem': intrinsics_problem, 'frame_conflict': frame_conflict,
              **(context or {})}
    stale = [role for role, age in ages_s.items() if age > stale_input_s]
    rejected = stats.rejected_images + stats.rejected_events + stats.rejected_odometry + stats.rejected_camera_info
    lost = {'messages lost in DDS': sum(counters.dds_lost.values()),
            'event packets lost (seq gaps)': stream_counters.get('decoder_lost_packets', 0),
            'images discarded by event-stream restarts': stream_counters.get('frames_reset_images', 0)}
    found = ([*problems] + [f'no {role} for over {stale_input_s:g} s' for role in stale]
             + ([f'{rejected} messages rejected'] if rejected else [])
             + ([f'{stats.failed_queries} failed queries'] if stats.failed_queries else [])
             + [f'{count} {what}' for what, count in lost.items() if count]
             + (['untrained network'] if untrained else [])
             + ([f'unusable CameraInfo ({intrinsics_problem}): verification without intrinsics, no relative pose']
                if intrinsics_problem else [])
             + ([f'{frame_conflict}: new places mix two frames'] if frame_conflict else [])
             + ([f'{counters.internal_errors} internal errors'] if counters.internal_errors else []))
    if counters.worker_restarted:
        level, found = HealthLevel.ERROR, ['keyframe worker died and was restarted', *found]
    else:
        level = HealthLevel.WARN if found else HealthLevel.OK
    summary = '; '.join([f'{stats.map_size} places, {stats.queries} queries, last '
                         f'{stats.last_latency_s * 1e3:.0f} ms', *found])
    return Health(level, summary, {key: str(value) for key, value in values.items()})


class HealthMonitor:
    """Input ages and rates between checks, and the check of a :class:`LoopClosurePipeline`.

    ``inputs`` are the roles whose silence is a problem (``images``, ``events``); the
    rates are of the messages accepted or rejected per second since the previous check
    (the first: since the monitor was made). Times are ``time.monotonic()`` seconds
    unless ``now`` is given.
    """

    def __init__(self, inputs: Iterable[str], *, stale_input_s: float, now: float | None = None) -> None:
        self._last_input: dict[str, float | None] = dict.fromkeys(inputs)
        self._stale_input_s = stale_input_s
        self._rate_base: tuple[float, dict[str, int]] = (time.monotonic() if now is None else now, {})

    def note_input(self, role: str, now: float | None = None) -> None:
        """A message of ``role`` arrived (roles not watched are ignored)."""
        if role in self._last_input:
            self._last_input[role] = time.monotonic() if now is None else now

    def ages(self, now: float | None = None) -> dict[str, float]:
        """Seconds since each watched input last arrived; ``inf`` for one that never did."""
        now = time.monotonic() if now is None else now
        return {role: now - arrived if arrived is not None else math.inf for role, arrived in self._last_input.items()}

    def rates(self, stats: PipelineStats, now: float | None = None) -> dict[str, float]:
        """Input rates (``images_hz``, ``event_messages_hz``) since the previous call; starts the next period."""
        now = time.monotonic() if now is None else now
        totals = {'images': stats.images + stats.rejected_images,
                  'event_messages': stats.event_messages + stats.rejected_events}
        previous_time, previous = self._rate_base
        elapsed = max(now - previous_time, 1e-9)
        self._rate_base = (now, totals)
        return {f'{name}_hz': (count - previous.get(name, 0)) / elapsed for name, count in totals.items()}

    def check(self, pipeline: LoopClosurePipeline, counters: CallerCounters, *,
              context: Mapping[str, str] | None = None, problems: Sequence[str] = (),
              now: float | None = None) -> Health:
        """The pipeline's health now (:func:`assess_health`, with the caller's ``problems``); starts the next period."""
        now = time.monotonic() if now is None else now
        stats = pipeline.stats
        return assess_health(stats, pipeline.ingestion.stream_counters, counters, ages_s=self.ages(now),
                             rates_hz=self.rates(stats, now), stale_input_s=self._stale_input_s,
                             map_mode=pipeline.config.map_mode, untrained=pipeline.untrained,
                             intrinsics_source=pipeline.intrinsics_source,
                             intrinsics_problem=pipeline.intrinsics_problem,
                             frame_conflict=pipeline.frame_conflict, context=context, problems=problems)
