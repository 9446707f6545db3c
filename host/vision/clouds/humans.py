"""People over frames: where a sensor saw them (the point-cloud detector's "human" detections, upright
clusters of a person's size that no station explains, detector.py; or a laser scan's sightings,
host/vision/scan_people.py) associated frame to frame into tracks with a position and a velocity, for
the workflows' safety stop and the base's human-aware navigation.

Each track is an alpha-beta filter on the floor position (a constant-velocity model: people walk
straight for the fraction of a second between frames); detections join the nearest predicted track
within GATE_M (each at most one), others start tracks, and a track unseen for MAX_COAST_S ends.

    tracker = HumanTracker()
    for cloud, t in frames:
        humans = [d for d in detect(cloud, models) if d.label == "human"]
        tracks = tracker.update([(d.pose.x_m, d.pose.y_m) for d in humans], t)
        # Track: id, x_m, y_m, vx_m_s, vy_m_s, frames, last_seen_s
"""
from __future__ import annotations

import math
from dataclasses import dataclass

GATE_M = 0.6
MAX_COAST_S = 1.0
ALPHA, BETA = 0.5, 0.2


@dataclass
class Track:
    id: int
    x_m: float
    y_m: float
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    frames: int = 1
    last_seen_s: float = 0.0

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vx_m_s, self.vy_m_s)


class HumanTracker:
    def __init__(self, gate_m: float = GATE_M, max_coast_s: float = MAX_COAST_S):
        self.gate_m, self.max_coast_s = gate_m, max_coast_s
        self.tracks: list[Track] = []
        self._next_id = 1

    def update(self, positions, time_s: float) -> list[Track]:
        """Add one frame's people, (x_m, y_m) in one fixed frame, seen at time_s; the live tracks."""
        pairs = []
        for track in self.tracks:
            dt = time_s - track.last_seen_s
            px, py = track.x_m + track.vx_m_s * dt, track.y_m + track.vy_m_s * dt
            for k, (x, y) in enumerate(positions):
                distance = math.hypot(x - px, y - py)
                if distance <= self.gate_m:
                    pairs.append((distance, track, k, px, py, dt))
        used_tracks, used = set(), set()
        for _, track, k, px, py, dt in sorted(pairs, key=lambda p: p[0]):
            if id(track) in used_tracks or k in used:
                continue
            used_tracks.add(id(track))
            used.add(k)
            rx, ry = positions[k][0] - px, positions[k][1] - py
            track.x_m, track.y_m = px + ALPHA * rx, py + ALPHA * ry
            if dt > 0:
                track.vx_m_s += BETA * rx / dt
                track.vy_m_s += BETA * ry / dt
            track.frames += 1
            track.last_seen_s = time_s
        for k, (x, y) in enumerate(positions):
            if k not in used:
                self.tracks.append(Track(self._next_id, x, y, last_seen_s=time_s))
                self._next_id += 1
        self.tracks = [t for t in self.tracks if time_s - t.last_seen_s <= self.max_coast_s]
        return list(self.tracks)
