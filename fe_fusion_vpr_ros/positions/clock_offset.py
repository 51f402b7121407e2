"""The clock offset of a GPS logger, estimated from the recording itself.

Brisbane-Event-VPR's NMEA files come from a separate logger whose clock is seconds off the
bag's, and public loaders disagree on the offset. An event camera on a moving vehicle
fires in proportion to the image motion, which grows with speed and all but stops when the
vehicle stops; the GPS track gives the speed on the logger's clock. The offset is the
shift that best lines the two up: :func:`estimate_clock_offset` bins the event times, takes
``log(1 + count)`` per bin (a busy scene or a flickering light should not dominate), turns
the fixes into speeds on the same bins (displacements over 2 s: single-fix noise would
swamp a stop), and picks the shift with the highest Pearson
correlation within ``max_offset_s`` (among shifts under which the two overlap for at least
half of the shorter one). Stops and starts make the peak sharp; a drive at a
constant speed has no timing in it, and the estimate says so through a low correlation or a
runner-up peak almost as high.

The offset has the sign of ``--gps-offset-s``: seconds added to the fix stamps to put them
on the recording's clock (a logger 8 s behind the bag: +8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fe_fusion_vpr_ros.positions.errors import PositionError

__all__ = ['ClockOffset', 'activity_histogram', 'estimate_clock_offset']

_NS = 1_000_000_000
#: A second peak at least this far from the best one is the runner-up (the correlation of a
#: shift next to the peak is always almost as high, and says nothing about ambiguity).
RUNNER_UP_SEPARATION_S = 3.0
#: Each shift tried must overlap at least this fraction of the shorter of the two signals.
MIN_OVERLAP_FRACTION = 0.5
#: GPS speeds are displacements over this many seconds (fix noise over one fix interval swamps a stop).
SPEED_WINDOW_S = 2.0


@dataclass(frozen=True)
class ClockOffset:
    """The best shift of the GPS clock and how much the recording supports it."""

    offset_s: float  # add to the fix stamps (``--gps-offset-s``)
    correlation: float  # Pearson correlation of activity and speed at that shift
    runner_up_s: float  # the best shift at least RUNNER_UP_SEPARATION_S away (nan if none)
    runner_up_correlation: float
    overlap_s: float  # seconds of recording that both signals cover at that shift

    @property
    def ambiguous(self) -> bool:
        """A weak peak (correlation under 0.3) or a runner-up within 0.1 of it: do not trust the value."""
        return self.correlation < 0.3 or self.correlation - self.runner_up_correlation < 0.1


def activity_histogram(counts: np.ndarray | None, start_ns: int, times_ns: np.ndarray, bin_ns: int) -> np.ndarray:
    """``counts`` (events per bin from ``start_ns``) with the events at ``times_ns`` added; grows as needed.

    Lets a caller count a long recording message by message without keeping its events.
    """
    counts = np.zeros(0, dtype=np.int64) if counts is None else counts
    times = np.asarray(times_ns, dtype=np.int64)
    if times.size == 0:
        return counts
    if times.min() < start_ns:
        msg = f'activity_histogram: an event at {int(times.min())} ns precedes the histogram start {start_ns} ns'
        raise PositionError(msg)
    added = np.bincount((times - start_ns) // bin_ns)
    if added.size > counts.size:
        counts = np.concatenate([counts, np.zeros(added.size - counts.size, dtype=np.int64)])
    counts[:added.size] += added
    return counts


def _speeds(times_s: np.ndarray, positions: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed every ``step_s`` seconds, from the displacement over SPEED_WINDOW_S around each time.

    Consecutive fixes of a receiver with half a metre of noise, 0.1 s apart, give speeds off
    by metres per second; over two seconds the noise is a tenth of a walking pace.
    """
    grid = np.arange(times_s[0], times_s[-1], step_s)
    track = np.stack([np.interp(grid, times_s, positions[:, axis]) for axis in range(positions.shape[1])], axis=1)
    half = max(1, round(SPEED_WINDOW_S / 2 / step_s))
    if len(grid) <= 2 * half:
        msg = (f'clock offset: the fixes span {times_s[-1] - times_s[0]:.1f} s, under the {SPEED_WINDOW_S:g} s '
               'speed window')
        raise PositionError(msg)
    speeds = np.linalg.norm(track[2 * half:] - track[:-2 * half], axis=1) / (2 * half * step_s)
    return grid[half:-half], speeds


def estimate_clock_offset(activity: ArrayLike, start_ns: int, bin_s: float, fix_stamps_ns: ArrayLike,
                          fix_positions: ArrayLike, *, max_offset_s: float = 30.0) -> ClockOffset:
    """The shift of the fix stamps that best lines their speed up with the event activity.

    ``activity``: events per bin of ``bin_s`` seconds from ``start_ns`` on the recording's
    clock (:func:`activity_histogram`); ``fix_stamps_ns`` and ``fix_positions`` (N, 2 or 3)
    metres in any local metric frame, on the logger's clock. Shifts from ``-max_offset_s``
    to ``max_offset_s`` in steps of one bin are tried.
    """
    counts = np.asarray(activity, dtype=np.float64).reshape(-1)
    stamps = np.asarray(fix_stamps_ns, dtype=np.int64).reshape(-1)
    positions = np.asarray(fix_positions, dtype=np.float64)
    if not (bin_s > 0 and max_offset_s >= 0):
        msg = f'clock offset: bin_s must be positive and max_offset_s non-negative, got {bin_s}, {max_offset_s}'
        raise PositionError(msg)
    if positions.ndim != 2 or len(positions) != len(stamps) or not np.isfinite(positions).all():
        msg = f'clock offset: need one finite position per fix stamp, got {positions.shape} for {len(stamps)} stamps'
        raise PositionError(msg)
    order = np.argsort(stamps, kind='stable')
    stamps, positions = stamps[order], positions[order]
    keep = np.concatenate([[True], np.diff(stamps) > 0])
    stamps, positions = stamps[keep], positions[keep]
    if len(stamps) < 3 or counts.size < 3:
        msg = f'clock offset: need at least 3 fixes and 3 bins of events, got {len(stamps)} and {counts.size}'
        raise PositionError(msg)
    speed_times, speeds = _speeds((stamps - start_ns) / _NS, positions, bin_s)  # s from start_ns, logger clock
    bin_centres = (np.arange(counts.size) + 0.5) * bin_s  # s from start_ns, recording clock
    signal = np.log1p(counts)
    steps = round(max_offset_s / bin_s)
    offsets = np.arange(-steps, steps + 1) * bin_s
    correlations = np.full(len(offsets), -np.inf)
    overlaps = np.zeros(len(offsets))
    # A shift that leaves only a sliver of overlap correlates a few bins by chance: each shift
    # must cover at least half of the shorter signal.
    needed = max(3, int(MIN_OVERLAP_FRACTION * min(counts.size, (speed_times[-1] - speed_times[0]) / bin_s)))
    for index, offset in enumerate(offsets):
        logger_times = bin_centres - offset  # what the logger's clock read at each bin
        inside = (logger_times >= speed_times[0]) & (logger_times <= speed_times[-1])
        if inside.sum() < needed:
            continue
        speed = np.interp(logger_times[inside], speed_times, speeds)
        activity_part = signal[inside]
        if speed.std() == 0 or activity_part.std() == 0:
            correlations[index] = 0.0
        else:
            correlations[index] = float(np.corrcoef(activity_part, speed)[0, 1])
        overlaps[index] = inside.sum() * bin_s
    if not np.isfinite(correlations).any():
        msg = (f'clock offset: the fixes ({(stamps[-1] - stamps[0]) / _NS:.1f} s from {int(stamps[0])} ns) and the '
               f'events ({counts.size * bin_s:.1f} s from {start_ns} ns) do not overlap within '
               f'+-{max_offset_s:g} s')
        raise PositionError(msg)
    best = int(np.argmax(correlations))
    far = np.abs(offsets - offsets[best]) >= RUNNER_UP_SEPARATION_S
    runner = int(np.argmax(np.where(far, correlations, -np.inf))) if far.any() else -1
    runner_ok = runner >= 0 and np.isfinite(correlations[runner])
    return ClockOffset(offset_s=float(offsets[best]), correlation=float(correlations[best]),
                       runner_up_s=float(offsets[runner]) if runner_ok else float('nan'),
                       runner_up_correlation=float(correlations[runner]) if runner_ok else float('-inf'),
                       overlap_s=float(overlaps[best]))
