"""The people round the mobile manipulator, from the MiR's safety scanners on zenoh
(floorloop/<cell>/base/<base>/scan/<scanner>, the cell file's [[laser_scanner]] entries: level
scanners; a tilting mount's scanner sees the floor and is left out): on every scan, its returns and
the other scanners' newest (taken within MERGE_S of it: one view of the people from every side the
base sees them) give the sightings (host/vision/scan_people.py), which go into one track list
(clouds/humans.HumanTracker), on the scans' clock (the capture times: the cell's clock, as the arm's
is). One scanner's returns alone would put a person's centre on the side it sees, and alternating
scanners would make that centre jump and the track's velocity with it.

    watch = PeopleWatch(session, cell)
    watch.people()                 # live tracks: id, x_m, y_m, vx_m_s, vy_m_s, last_seen_s
    watch.nearest(x_m, y_m)        # (distance, track) of the nearest person, (inf, None) with none
    watch.humans()                 # the same as the operator's interface draws them (host/ui/live.py)
    watch.scans_rejected           # messages that were not scans (a garbled or foreign sender)

A message that is not a scan, or a scan without its base pose, is counted and dropped: it never
stops the watch or the tracks.
"""
from __future__ import annotations

import logging
import math
import threading

import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.cells.description import CellDescription
from floorloop.host.vision.clouds.humans import HumanTracker, Track
from floorloop.host.vision.scan_identification import scan_points_world
from floorloop.host.vision.scan_people import FloorMap, people_in_points
from floorloop.protocol.laser_scans import LaserFormatError, decode_scan

MERGE_S = 0.1  # the scanners' scans this close in time are one view (12.5 Hz scanners: 0.08 s apart)
WALKING_M_S = 0.25  # slower is the track's noise: no heading

log = logging.getLogger(__name__)


class PeopleWatch:
    def __init__(self, session, cell: CellDescription, base: str = "mir"):
        if not cell.laser.scanners:
            raise ValueError(f"cell {cell.name} has no [[laser_scanner]] on its base to watch for people")
        self.floor = FloorMap.from_cell(cell)
        self.tracker = HumanTracker()
        self.scanners = {spec.name for spec in cell.laser.scanners}
        self._lock = threading.Lock()
        self.now_s = -math.inf  # the newest scan's capture time
        self.scans_used = 0
        self.scans_rejected = 0
        self._newest: dict[str, tuple[float, np.ndarray]] = {}  # scanner -> (capture time, returns on the floor)
        self._subscriber = session.declare_subscriber(zenoh_keys.laser_scan(cell.name, base), self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            scan = decode_scan(sample.payload.to_bytes())
            if scan.scanner not in self.scanners:
                return
            points, _ = scan_points_world([scan])
        except (LaserFormatError, ValueError) as exc:
            with self._lock:
                self.scans_rejected += 1
            log.debug("people watch: dropped a message: %s", exc)
            return
        with self._lock:
            t = scan.timestamp_s
            if t < self.now_s - self.tracker.max_coast_s:
                return  # older than the tracks' memory
            self._newest[scan.scanner] = (t, points)
            view = np.vstack([p for seen, p in self._newest.values() if abs(seen - t) <= MERGE_S])
            self.now_s = max(self.now_s, t)
            self.tracker.update([(s.x_m, s.y_m) for s in people_in_points(view, self.floor)], t)
            self.scans_used += 1

    def people(self) -> list[Track]:
        """The live tracks (seen within the tracker's coast time of the newest scan)."""
        with self._lock:
            return [Track(**vars(t)) for t in self.tracker.tracks
                    if self.now_s - t.last_seen_s <= self.tracker.max_coast_s]

    def nearest(self, x_m: float, y_m: float) -> tuple[float, Track | None]:
        best = (math.inf, None)
        for track in self.people():
            distance = math.hypot(track.x_m - x_m, track.y_m - y_m)
            if distance < best[0]:
                best = (distance, track)
        return best

    def humans(self) -> list[dict]:
        """The live tracks as the operator's interface takes people (host/ui/live.py's humans source):
        id, x_m, y_m, t_s (last seen, on the scans' clock), and heading_rad for a walking person."""
        return [{"id": f"person {t.id}", "x_m": t.x_m, "y_m": t.y_m, "t_s": t.last_seen_s,
                 **({"heading_rad": math.atan2(t.vy_m_s, t.vx_m_s)} if t.speed_m_s >= WALKING_M_S else {})}
                for t in self.people()]

    def close(self) -> None:
        self._subscriber.undeclare()
