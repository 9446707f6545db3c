"""The cell's MiR bases in the emulator: the [mir] base and every [[mir_base]] (cells/mir_bases.py), each
one MirEmulator (sim_bridge/mir/: its own base, mission queue, battery, and its REST and Modbus
servers on its own addresses) on the cell's clock, and each with the cell's laser scanners
([[laser_scanner]], [tilt_scanner]) publishing on floorloop/<cell>/base/<name>/scan/<scanner>. The
coupling: every base is a body in every other base's laser scene, at its true pose (moved every
COUPLING_PERIOD_S of sim time), so each base's scanners see the others.

The floor (every FLOOR_PERIOD_S of sim time): the people walk (sim_bridge/humans.py, shown in the laser and
camera scenes), and every base's safety fields ([mir_safety], mir/safety_fields.py) get the people's and the
other bases' outlines, so a base slows and stops for a person or another base in its fields. The closest
each base came to each person and to each other base (outline to outline) and the contacts are measured
here, on the truth (floor_state()).

manipulator.py owns one CellBases; the arm, the cameras and the workpieces ride on the [mir] base.
"""
from __future__ import annotations

import threading
from dataclasses import replace
from functools import partial

import numpy as np

from floorloop.cells.description import CellDescription, MirBaseSpec
from floorloop.cells.mir_bases import PRIMARY_BASE, mir_bases
from floorloop.cells.sensor_specs import floor_matrix
from floorloop.sim_bridge.clock import SimClock
from floorloop.sim_bridge.humans import Humans
from floorloop.sim_bridge.mir.base import BaseLimits, map_from_spec
from floorloop.sim_bridge.mir.emulator import MirConfig, MirEmulator, Pose
from floorloop.sim_bridge.mir.safety_fields import contact, footprint
from floorloop.sim_bridge.sensors.laser_devices import LaserScanners
from floorloop.sim_bridge.sensors.scene import Scene

COUPLING_PERIOD_S = 0.01
FLOOR_PERIOD_S = 0.02  # the people's steps and the fields' view of the floor (the scanners scan every 80 ms)
SCANNER_SEED_STRIDE = 1000  # base k's scanners draw their noise from seed + k * this ([mir]: the seed itself)


def mir_config(cell: CellDescription, base: MirBaseSpec, password: str, any_port: bool = False) -> MirConfig:
    """The emulator's configuration of one base; any_port: port 0 on the cell file's hosts (tests)."""
    rest, modbus = base.rest_address, base.modbus_address
    named = {} if base.name == PRIMARY_BASE else {"robot_name": base.name}
    return MirConfig(host=rest[0], http_port=0 if any_port else rest[1], modbus_port=0 if any_port else modbus[1],
                     user=cell.mir.user, password=password, floor=map_from_spec(cell.mir.map),
                     start_pose=Pose(base.start.x_m, base.start.y_m, base.start.heading_rad),
                     battery_percent=base.battery_percent, safety=cell.people.safety, **named)


class CellBases:
    def __init__(self, cell: CellDescription, clock: SimClock, password: str, any_port: bool = False):
        """cell: a cell with a [mir] section; the bases step on clock; password: every base's (the one [mir] user)."""
        self.cell = cell
        self.emulators: dict[str, MirEmulator] = {
            base.name: MirEmulator(mir_config(cell, base, password, any_port), clock) for base in mir_bases(cell)}
        self.scanners: dict[str, LaserScanners] = {}
        self._clock = clock
        self.humans = Humans(cell, cell.sim.seed)
        self.closest_m: dict[str, float] = {}  # "<base>|human/<name>" or "<base>|base/<other>": the smallest gap
        self.contacts: dict[str, int] = {}  # the same pairs: how many times a moving base's outline met the other's
        self.walked_into: dict[str, int] = {}  # how many times a person walked into a base (it would have missed them)
        self._before: dict = {}  # the outlines a floor step ago
        self._touching: set[str] = set()
        self._floor_lock = threading.Lock()  # the gaps: measured on the clock's thread, read by the state's
        first = next(iter(self.emulators.values()), None)
        limits = first.base.limits if first else BaseLimits()
        self._body_m = (limits.length_m, limits.width_m)
        self.step_floor(0.0)
        clock.add("floor", FLOOR_PERIOD_S, self.step_floor)

    @property
    def primary(self) -> MirEmulator:
        return self.emulators[PRIMARY_BASE]

    def emulator(self, name: str | None) -> MirEmulator:
        """A base by name (None: the [mir] base)."""
        if (name or PRIMARY_BASE) not in self.emulators:
            raise ValueError(f"no MiR base {name!r} (bases: {', '.join(self.emulators)})")
        return self.emulators[name or PRIMARY_BASE]

    def add_scanners(self, seed: int, scene: Scene | None = None) -> None:
        """The cell's laser scanners on every base (when it has any); scene: the [mir] base's (people the
        cameras see too), shared by all bases so they see the same people."""
        if not (self.cell.laser.scanners or self.cell.laser.tilt_scanner):
            return
        scene = scene if scene is not None else Scene(replace(self.cell, humans=()))  # humans.py walks them
        self.humans.show_in(scene)
        for k, name in enumerate(self.emulators):
            self.scanners[name] = LaserScanners(self.cell, partial(self.base_in_world, name),
                                                seed + k * SCANNER_SEED_STRIDE, scene, base_name=name)
        self.couple(0.0)
        if len(self.emulators) > 1:  # with one base there is nobody to place in its scene
            self._clock.add("bases", COUPLING_PERIOD_S, self.couple)

    def base_in_world(self, name: str) -> np.ndarray:
        pose = self.emulators[name].pose()
        return floor_matrix(pose.x_m, pose.y_m, pose.heading_rad)

    def couple(self, _period_s: float) -> None:
        """Every base where it really is, in every other base's laser scene."""
        poses = {name: emulator.pose() for name, emulator in self.emulators.items()}
        for name, scanners in self.scanners.items():
            for other, pose in poses.items():
                if other != name:
                    scanners.scene.place_base(other, pose.x_m, pose.y_m, pose.heading_rad)

    def step_floor(self, dt_s: float) -> None:
        """The people's step, then every base's fields' view of the others, and the gaps measured."""
        bases = {name: footprint(e.pose(), *self._body_m) for name, e in self.emulators.items()}
        self.humans.step(dt_s, list(bases.values()))
        people = self.humans.outlines()
        for name, emulator in self.emulators.items():
            others = [(f"base/{other}", outline) for other, outline in bases.items() if other != name]
            emulator.set_field_obstacles(people + others)
        with self._floor_lock:
            self._measure(bases, people)
            self._before = {**{f"human/{n}": o for n, o in people}, **{f"base/{n}": o for n, o in bases.items()}}

    def _measure(self, bases: dict, people: list) -> None:
        for name in bases:
            others = [(f"base/{other}", outline) for other, outline in bases.items() if other > name]  # pairs once
            for other, outline in people + others:
                pair = f"{name}|{other}"
                gap = float(bases[name].distance(outline))
                self.closest_m[pair] = min(self.closest_m.get(pair, gap), gap)
                touching = gap == 0.0 and contact(bases[name], outline)
                if touching and pair not in self._touching:
                    # Who moved into whom: had the person stood where they were a step ago, would the base have met them?
                    by_the_base = other.startswith("base/") or contact(bases[name], self._before.get(other, outline))
                    tally = self.contacts if by_the_base else self.walked_into
                    tally[pair] = tally.get(pair, 0) + 1
                self._touching = (self._touching | {pair}) if touching else (self._touching - {pair})

    def place_human(self, payload) -> str:
        """A person from a [[human_walk]] table (the `human` verb); their closest gaps are measured afresh."""
        walk = self.humans.place(payload)
        with self._floor_lock:
            for pair in [p for p in self.closest_m if p.endswith(f"|human/{walk.name}")]:
                del self.closest_m[pair]
        return walk.name

    def measure_afresh(self) -> None:
        """The closest gaps from now on (a run's own, not the emulator's since it started); contacts keep counting."""
        with self._floor_lock:
            self.closest_m.clear()

    def floor_state(self) -> dict:
        """The people, and per base and person / other base: the closest gap (m) and the contacts so far."""
        with self._floor_lock:
            gaps = {"closest_m": dict(self.closest_m), "contacts": dict(self.contacts),
                    "walked_into": dict(self.walked_into)}
        return {"humans": self.humans.state_dict(), **gaps}

    def start(self, clock: SimClock, session=None, cell_name: str = "default") -> None:
        for emulator in self.emulators.values():
            emulator.start()
        for scanners in self.scanners.values():
            scanners.start(clock, session, cell_name)

    def stop(self) -> None:
        for scanners in self.scanners.values():
            scanners.stop()
        for emulator in self.emulators.values():
            emulator.stop()

    def others(self) -> dict[str, MirEmulator]:
        """The [[mir_base]] bases (not the [mir] one)."""
        return {name: e for name, e in self.emulators.items() if name != PRIMARY_BASE}

    def endpoints(self) -> dict:
        """The [[mir_base]] bases' addresses: {name: {"rest": url, "modbus": "host:port"}}."""
        return {name: {"rest": e.endpoints()["rest"], "modbus": "%s:%d" % tuple(e.endpoints()["modbus"])}
                for name, e in self.others().items()}

    def state_dict(self) -> dict:
        """The [[mir_base]] bases' states, as MirEmulator.state_dict, by name."""
        return {name: {**e.state_dict(), **({"laser": self.scanners[name].truth()} if name in self.scanners else {})}
                for name, e in self.others().items()}
