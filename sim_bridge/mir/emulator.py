"""One emulated MiR: the base, its mission engine and the REST and Modbus servers, stepped in sim time by
the cell's clock or by a real-time clock of its own (sim_bridge/clock.py).

    emulator = MirEmulator(MirConfig(http_port=0, modbus_port=0, speed_factor=10.0))
    emulator.start()            # boots (REST answers 503 for boot_time_s), then serves
    emulator.endpoints()        # {"rest": "http://127.0.0.1:.../api/v2.0.0/", "modbus": ("127.0.0.1", ...)}
    emulator.stop()
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from floorloop.cells.description import Obstacle
from floorloop.cells.human_specs import MirSafety
from floorloop.sim_bridge.clock import SimClock
from floorloop.sim_bridge.fieldbus.modbus_tcp_device import ModbusTcpConfig, ModbusTcpDevice
from floorloop.sim_bridge.geometry import Pose
from floorloop.sim_bridge.mir.base import MirBase, MirMap, default_map
from floorloop.sim_bridge.mir.mission_engine import MissionEngine
from floorloop.sim_bridge.mir.mission_store import MissionStore
from floorloop.sim_bridge.mir.modbus import MirRegisterMap
from floorloop.sim_bridge.mir.rest_server import HttpLimits, MirRestServer
from floorloop.sim_bridge.mir.safety_fields import SafetyFields

_log = logging.getLogger(__name__)
# errors[] entry for a fault of the emulator's own model (MiR's internal error code list is not public)
STEP_FAILED = {"code": 3999, "module": "MissionController", "description": "Internal error: the robot's control step failed"}


@dataclass
class MirConfig:
    host: str = "127.0.0.1"
    http_port: int = 8080            # the robot answers on 80; 0 picks a free port
    modbus_port: int = 5020          # the robot answers on 502; 0 picks a free port
    user: str = "Distributor"
    password: str = "distributor"
    floor: MirMap = field(default_factory=default_map)
    start_pose: Pose = field(default_factory=lambda: Pose(2.0, 2.0, 0.0))
    battery_percent: float = 80.0
    robot_name: str = "MiR_Emulated"
    speed_factor: float = 1.0        # simulated seconds per real second (tests run missions faster)
    step_s: float = 0.05             # simulated time per engine step
    boot_time_s: float = 0.0         # sim seconds the REST API answers 503 after start()
    modbus_wire_offset: int = 1      # documented register number minus this is the wire address
    rest_limits: HttpLimits = field(default_factory=HttpLimits)  # connections and request deadlines
    safety: MirSafety | None = None  # its safety scanners' fields ([mir_safety]; None: not modelled)


class MirEmulator:
    def __init__(self, config: MirConfig | None = None, clock: SimClock | None = None):
        """clock: the cell's (its owner starts it); None: a clock of its own at speed_factor x real time,
        which catches up at most one real second, so a stalled machine slows the robot instead of jumping it."""
        self.config = config = config or MirConfig()
        self.base = MirBase(config.floor, config.start_pose, config.battery_percent)
        if config.safety is not None:
            self.base.safety = SafetyFields(config.safety, self.base.limits.length_m, self.base.limits.width_m)
        self.engine = MissionEngine(MissionStore(config.floor, config.robot_name), self.base)
        self._booting_until_s = math.inf  # uptime it serves from; not before start()
        self.rest = MirRestServer(self.engine, config.host, config.http_port, {config.user: config.password}, self.booting,
                                  config.rest_limits)
        self.modbus = ModbusTcpDevice(MirRegisterMap(self.engine, config.modbus_wire_offset),
                                      ModbusTcpConfig(config.host, config.modbus_port), name="mir-modbus")
        self._own_clock = clock is None
        self.clock = clock or SimClock(config.speed_factor, max_lag_s=config.speed_factor, name="mir-clock")
        self.clock.add("mir", config.step_s, self.step)

    # --- life cycle ----------------------------------------------------------------------------
    def start(self, step_in_real_time: bool = True) -> None:
        """Serves REST and Modbus; on a clock of its own, starts it unless the caller (a world in
        lockstep) calls step() itself."""
        self._booting_until_s = self.engine.clock_s + self.config.boot_time_s
        self.rest.start()
        self.modbus.start()
        if step_in_real_time and self._own_clock:
            self.clock.start()

    def stop(self) -> None:
        if self._own_clock:
            self.clock.stop()
        self.rest.stop()
        self.modbus.stop()

    def __enter__(self) -> "MirEmulator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def step(self, dt_s: float) -> None:
        """One deterministic step in simulated time (the clock calls it; tests may too). A fault of the
        model is logged once and shows as the robot's error (state 12, its mission aborted); the
        robot goes on stepping, and answering, until the error is cleared."""
        with self.engine.lock:
            try:
                self.engine.step(dt_s)
            except Exception:
                if STEP_FAILED not in self.engine.errors:
                    _log.exception("the MiR's step failed")
                    self.engine.fail(dict(STEP_FAILED))
                    if self.engine.current is not None:
                        self.engine.abort(self.engine.current, STEP_FAILED["description"])

    # --- what the world and `floorloop sim` read ---------------------------------------------
    def booting(self) -> bool:
        return self.engine.clock_s < self._booting_until_s  # uptime: a paused sim stays booting

    def endpoints(self) -> dict:
        host, port = self.rest.address
        return {"rest": f"http://{host}:{port}/api/v2.0.0/", "modbus": self.modbus.address}

    def pose(self) -> Pose:
        """Where the base really is in the world (m, rad), whatever it believes."""
        with self.engine.lock:
            return Pose(self.base.truth.x_m, self.base.truth.y_m, self.base.truth.heading_rad)

    def docked_at(self) -> str | None:
        """The charger whose contacts the base sits on (for a charging-station model), or None."""
        with self.engine.lock:
            return self.base.docked_at()

    def state_dict(self) -> dict:
        with self.engine.lock:
            e, here = self.engine, self.base.estimate()
            return {"state_id": e.state_id, "mission_text": e.mission_text, "battery_percent": self.base.battery_percent,
                    "x_m": self.base.truth.x_m, "y_m": self.base.truth.y_m, "heading_rad": self.base.truth.heading_rad,
                    "estimate": (here.x_m, here.y_m, here.heading_rad), "localized": self.base.localized,
                    "linear_m_s": self.base.linear_m_s, "angular_rad_s": self.base.angular_rad_s,
                    "mission_queue_id": e.current.id if e.current else None, "errors": [dict(x) for x in e.errors],
                    "docked_at": self.base.docked_at(), "sim_time_s": e.clock_s,
                    **({"safety": {**self.base.safety.state_dict(), "replans": self.base.replans, "backoffs": self.base.backoffs}}
                       if self.base.safety is not None else {})}

    def set_field_obstacles(self, obstacles: list) -> None:
        """What is on the floor for its safety scanners' fields now: [(name, shapely outline in the world)]."""
        with self.engine.lock:
            if self.base.safety is not None:
                self.base.safety.obstacles = obstacles

    def set_plug_charging(self, power_w: float) -> None:
        """A charging plug on the base's cable is in a live socket: the battery takes power_w (0: none)."""
        with self.engine.lock:
            self.base.plug_charge_w = max(0.0, float(power_w))

    # --- faults ------------------------------------------------------------------------------
    def set_emergency_stop(self, pressed: bool) -> None:
        """Pressed: everything stops (state 10). Released: the robot waits in Pause."""
        with self.engine.lock:
            self.engine.set_emergency_stop(pressed)

    def block_path(self, x_min_m: float, y_min_m: float, x_max_m: float, y_max_m: float, name: str = "blockage") -> None:
        """An obstacle that is not on the map appears on the floor (a pallet left in the aisle)."""
        with self.engine.lock:
            self.base.add_obstacle(Obstacle(name, x_min_m, x_max_m, y_min_m, y_max_m))

    def clear_blockages(self) -> None:
        with self.engine.lock:
            self.base.clear_obstacles()

    def fail_localization(self) -> None:
        """AMCL loses the base: the estimate jumps, state Error, moves fail until relocalised."""
        with self.engine.lock:
            self.engine.fail_localization()

    def reboot(self, boot_time_s: float = 5.0) -> None:
        """The REST API answers 503 service_unavailable for boot_time_s sim seconds."""
        self._booting_until_s = self.engine.clock_s + boot_time_s
