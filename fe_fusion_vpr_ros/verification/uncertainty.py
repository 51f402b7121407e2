"""How far to trust a verified relative pose: a diagonal covariance in the base frame, from measured errors.

A pose graph weighs each loop closure by its information, so an edge with a night
event-feature pose (yaw errors to 16 degrees) must not weigh as much as a daytime one with
200 inliers. :func:`edge_variances` gives the variances on [x, y, z, roll, pitch, yaw] of
the base frame (REP 103, what :meth:`CameraMounting.to_base` gives) of one verified pose,
from its method, the features it matched (modality) and its inlier count:

- rotation: sigma = :data:`EDGE_SIGMAS_DEG` (the sigma at 30 inliers of that method and
  modality, per axis) x sqrt(30 / inliers), at most :data:`MAX_SHRINK` times smaller.
  Measured on the simulator's true revisits (``bench/bench_edge_uncertainty.py``,
  ``bench/results/bench_edge_uncertainty.md``): the RMS per inlier bin follows that
  scaling for the yaw;
- translation: two views give a direction, not a length. x, y, z carry the variance of
  the *unit* direction ``btx``..``btz`` (each axis the squared direction sigma in radians,
  the error of a unit vector turned by a small angle; dimensionless). A consumer that
  takes the length s from elsewhere (the map positions of both ends, odometry) has a
  metric translation s x direction with variance s^2 x these plus the variance of s;
- ``rotation`` edges (too little parallax for a translation) carry no translation
  information: x, y, z are :data:`UNKNOWN_VARIANCE`;
- no pose (``fundamental``, ``homography``: no intrinsics; failed; not run): None.

A modality without a measured row (a future one) takes the largest sigma measured for
that method, so an unmeasured edge is never trusted more than the worst measured one.
"""

from __future__ import annotations

import math

from fe_fusion_vpr_ros.verification.errors import VerificationError
from fe_fusion_vpr_ros.verification.geometry import MIN_INLIERS

__all__ = ['EDGE_SIGMAS_DEG', 'MAX_SHRINK', 'UNKNOWN_VARIANCE', 'edge_variances']

#: Variance of what an edge does not know (large, as robot_localization and GTSAM read it).
UNKNOWN_VARIANCE = 1e6
#: Sigmas (degrees) at MIN_INLIERS inliers: (roll, pitch, yaw, translation direction) per (method, modality);
#: direction NaN where the method gives none. From bench/results/bench_edge_uncertainty.md.
EDGE_SIGMAS_DEG: dict[tuple[str, str], tuple[float, float, float, float]] = {
    ('essential', 'intensity'): (0.68, 0.55, 1.48, 9.88),
    ('essential', 'events'): (1.04, 1.16, 2.75, 17.05),  # direction from 2 pairs only: a rough figure
    ('rotation', 'intensity'): (1.84, 0.47, 1.49, math.nan),
    ('rotation', 'events'): (11.28, 3.35, 2.93, math.nan),
}
#: sqrt(30 / inliers) stops shrinking the sigmas here (16 times min_inliers): more matches of one
#: view pair do not remove the errors that all of them share (calibration, rolling shutter, the scene).
MAX_SHRINK = 4.0
_POSE_METHODS = ('essential', 'rotation')


def _sigmas(method: str, modality: str) -> tuple[float, float, float, float]:
    measured = EDGE_SIGMAS_DEG.get((method, modality))
    if measured is not None:
        return measured
    rows = [sigmas for (m, _), sigmas in EDGE_SIGMAS_DEG.items() if m == method]
    return tuple(max(row[axis] for row in rows) for axis in range(4))  # type: ignore[return-value]


def edge_variances(method: str, modality: str, inliers: int) -> tuple[float, float, float, float, float, float] | None:
    """Variances on [x, y, z, roll, pitch, yaw] (base frame) of one verified pose; None without a pose.

    See the module docstring: x, y, z are of the unit translation direction (or
    :data:`UNKNOWN_VARIANCE` for a rotation-only edge), roll, pitch, yaw in rad^2.
    """
    if method not in _POSE_METHODS:
        return None
    if inliers < 1:
        msg = f'edge_variances: a verified pose has inliers, got {inliers!r}'
        raise VerificationError(msg)
    shrink = min(MAX_SHRINK, math.sqrt(inliers / MIN_INLIERS))  # below 1 (grows) under min_inliers 30
    roll, pitch, yaw, direction = (math.radians(s) / shrink for s in _sigmas(method, modality))
    translation = UNKNOWN_VARIANCE if method == 'rotation' else direction ** 2
    return (translation, translation, translation, roll ** 2, pitch ** 2, yaw ** 2)
