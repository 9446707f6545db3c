"""Plane geometry the emulators share (SI: m, rad): poses on the floor, arcs, headings."""
from __future__ import annotations

import math
from dataclasses import dataclass


def wrap_angle(angle_rad: float) -> float:
    """The same angle in (-pi, pi], so headings compare and subtract without a 2 pi jump."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


@dataclass
class Pose:
    x_m: float
    y_m: float
    heading_rad: float


def advance(pose: Pose, linear_m_s: float, angular_rad_s: float, dt_s: float) -> Pose:
    """Exact arc integration of a constant twist."""
    dtheta = angular_rad_s * dt_s
    if abs(dtheta) < 1e-9:
        dx, dy = linear_m_s * dt_s * math.cos(pose.heading_rad), linear_m_s * dt_s * math.sin(pose.heading_rad)
    else:
        radius = linear_m_s / angular_rad_s
        dx = radius * (math.sin(pose.heading_rad + dtheta) - math.sin(pose.heading_rad))
        dy = -radius * (math.cos(pose.heading_rad + dtheta) - math.cos(pose.heading_rad))
    return Pose(pose.x_m + dx, pose.y_m + dy, wrap_angle(pose.heading_rad + dtheta))


def along_legs(starts, legs, lengths, s_m: float) -> tuple[float, float, float]:
    """(x, y, heading) s_m along a walk of straight legs (legs[k], lengths[k] long, from starts[k]: numpy
    arrays), s_m from 0 to their total; the heading is the leg's."""
    ends = lengths.cumsum()
    k = min(int(ends.searchsorted(s_m, side="right")), len(legs) - 1)
    x, y = starts[k] + legs[k] / lengths[k] * (s_m - (ends[k - 1] if k else 0.0))
    return float(x), float(y), math.atan2(legs[k, 1], legs[k, 0])
