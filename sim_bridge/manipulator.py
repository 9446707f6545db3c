"""The cell's mobile manipulator and workstations, emulated together in one process: the MiR base
(REST and Modbus TCP), the UR5e on it (RTDE, dashboard, script ports), the Robotiq 2F-85 (Modbus
RTU on a pseudo-terminal, and its URCap socket on the arm's address), the vacuum tool on the arm's
tool IO, and the stations (Modbus TCP). The coupling between them is the world's:
- the arm rides on the base: its TCP in the world is the base's pose, then the mount, then the arm;
- the vacuum tool listens to the arm's tool outputs and reports on its tool input;
- the charging station's contacts close while the base sits docked on its charger;
- the wrist camera and the ToF camera (sim_bridge/sensors/) see the scene from the flange's pose in the world:
  base pose -> arm mount -> UR5e joints (forward kinematics) -> flange -> the camera's mount.

It is its own process (`python -m floorloop.sim_bridge.manipulator`, which `floorloop sim` starts),
because the UR controller runs at 500 Hz in Python and must not share an interpreter lock with the
robots' 1 kHz physics and the camera renderer. It publishes its state on zenoh under
floorloop/<cell>/sim/manipulator/state and takes faults as queries on
floorloop/<cell>/sim/manipulator/control/fault (see ManipulatorCell.inject_fault).

Every device steps on one SimClock (sim_bridge/clock.py): with --follow-sim-clock (as `floorloop sim`
starts it) it follows the runner's clock on floorloop/<cell>/sim/clock, so the sim's pause, resume,
step and speed reach the devices; without it, the clock runs in real time.

The cell file's sections: [mir] (with [mir.map]), [ur], [gripper], [[station]]; see cells/default.toml.
More MiR bases ([[mir_base]], cells/mir_bases.py) run beside the [mir] one (sim_bridge/cell_bases.py):
their endpoints under "mir_bases", their states under the state's "mir_bases", the mir_* faults take "base".
People walk on the MiR's side ([[human]], [[human_walk]]; sim_bridge/humans.py) and are placed or removed at run
time by the `human` and `human_remove` verbs; every base's safety fields slow and stop it for them and for the
other bases ([mir_safety]); the state's "floor" has them and the closest gaps measured.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import replace
from functools import partial

import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellDescription, GripperSpec, UrSpec, load_cell
from floorloop.cells.secrets_file import load_zenoh_secrets
from floorloop.cells.sensor_specs import floor_matrix
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.sim_bridge.cell_bases import CellBases
from floorloop.sim_bridge.clock import CLOCK_HEARTBEAT_S, SimClock
from floorloop.sim_bridge.control import declare_control, parse_json
from floorloop.sim_bridge.emulated_secrets import sim_mir_password
from floorloop.sim_bridge.end_effectors.gripper_device import GripperConfig, GripperDevice
from floorloop.sim_bridge.end_effectors.robotiq_2f85 import Fault as GripperFault
from floorloop.sim_bridge.end_effectors.vacuum_tool import VacuumTool, VacuumToolConfig
from floorloop.sim_bridge.fieldbus.modbus_tcp_device import ModbusTcpConfig
from floorloop.sim_bridge.sensors.devices import ManipulatorSensors
from floorloop.sim_bridge.stations.charging_station import ChargingStation
from floorloop.sim_bridge.stations.device import StationConfig, StationDevice
from floorloop.sim_bridge.stations.job_stations import LaserCutter, PrintingMachine
from floorloop.sim_bridge.ur.emulator import UrConfig, UrEmulator, free_loopback_host
from floorloop.sim_bridge.ur.kinematics import jacobian, joint_frames
from floorloop.sim_bridge.workpieces.world import Workpieces

STATION_MODELS = {"printer": PrintingMachine, "laser_cutter": LaserCutter, "charger": ChargingStation}
COUPLING_PERIOD_S = 0.01
STATE_PERIOD_S = 0.1


class ManipulatorCell:
    def __init__(self, cell: CellDescription, ports: str = "cell", follow_sim_clock: bool = False,
                 sensors: bool = True):
        """cell: a cell with a [mir] section. ports: "cell" binds the cell file's addresses; "any" picks
        free ones (tests, parallel runs). follow_sim_clock: step on the runner's clock (over zenoh),
        not in real time. sensors: render the wrist and ToF cameras (when the cell has them)."""
        self.cell = cell
        self.clock = SimClock(follow=follow_sim_clock, name="manipulator-clock")
        self.mir_password = sim_mir_password(cell)
        anywhere = ports == "any"
        ur, gripper = cell.ur or UrSpec(), cell.gripper or GripperSpec()

        def address(host_port: tuple[str, int]) -> tuple[str, int]:
            return (host_port[0], 0) if anywhere else host_port

        ur_host = free_loopback_host() if anywhere else ur.host
        self.bases = CellBases(cell, self.clock, self.mir_password, anywhere)  # [mir] and every [[mir_base]]
        self.mir = self.bases.primary
        mount = ur.mount
        self.ur = UrEmulator(UrConfig(host=ur_host, mount_x_m=mount.x_m, mount_y_m=mount.y_m,
                                      mount_z_m=mount.z_m, mount_yaw_rad=mount.yaw_rad), self.clock)
        self.gripper = GripperDevice(GripperConfig(slave_id=gripper.slave_id, serial_link=gripper.serial_link,
                                                   urcap_host=ur_host, urcap_port=63352), self.clock)
        self.vacuum = VacuumTool(VacuumToolConfig(), report_input=self.ur.set_tool_digital_input)
        self.ur.add_tool_output_observer(self.vacuum.set_tool_output)
        self.clock.add("vacuum", COUPLING_PERIOD_S, self.vacuum.step)
        self.stations: dict[str, StationDevice] = {}
        for station in cell.stations:
            host, port = address(station.modbus_address)
            self.stations[station.name] = StationDevice(station.name, STATION_MODELS[station.kind](),
                                                        StationConfig(ModbusTcpConfig(host, port)), self.clock)
        self._chargers = {s.name: s.charger_position for s in cell.stations if s.kind == "charger"}
        # The sheets, the vacuum module, the lid, the plug (sim_bridge/workpieces/): coupled to the
        # fingertip, the gripper, the vacuum on the tool IO, the stations and the base.
        self.workpieces = None
        if cell.workpieces is not None and cell.ur is not None:
            fingertip = np.eye(4)
            fingertip[2, 3] = cell.workpieces.fingertip_z_m
            self.workpieces = Workpieces(
                cell, lambda: self.flange_in_world()[1] @ fingertip,
                lambda: floor_matrix(self.mir.pose().x_m, self.mir.pose().y_m, self.mir.pose().heading_rad),
                self.gripper.model, self.vacuum, self.ur.protective_stop,
                {name: d.model for name, d in self.stations.items()}, cell.sim.seed)
            self.clock.add("workpieces", COUPLING_PERIOD_S, self.workpieces.step)
        self.clock.add("coupling", COUPLING_PERIOD_S, self._couple)
        self.clock.add("state", STATE_PERIOD_S, self._publish_state)
        self._arm_mount = floor_matrix(mount.x_m, mount.y_m, mount.yaw_rad, mount.z_m)
        self.sensors = (ManipulatorSensors(replace(cell, humans=()), self.flange_in_world, cell.sim.seed)
                        if sensors and (cell.wrist_camera or cell.tof_camera) else None)
        if self.sensors is not None:  # the people walk on the clock (humans.py), in the cameras' scene too
            self.bases.humans.show_in(self.sensors.scene)
        # Every base's laser scanners see the same scene (its people) from its pose, and the other bases
        # (sensors/laser_devices.py, cell_bases.py).
        if sensors:
            self.bases.add_scanners(cell.sim.seed, self.sensors.scene if self.sensors is not None else None)
        self.scanners = self.bases.scanners.get("mir")
        self._publisher = None
        self._queryable = None
        self._clock_samples = None
        self._clock_reports = None
        self._clock_reported_wall_s = 0.0

    # -------------------------------------------------------------------------------- life cycle

    def start(self, session=None, cell_name: str = "default") -> None:
        self.bases.start(self.clock, session, cell_name)  # the MiR bases and their laser scanners
        self.ur.start()
        self.gripper.start()
        for station in self.stations.values():
            station.start()
        if self.sensors is not None:
            self.sensors.start(self.clock, session, cell_name)
        if session is not None:
            self._publisher = session.declare_publisher(zenoh_keys.manipulator_state(cell_name))
            self._queryable = declare_control(session, partial(zenoh_keys.manipulator_control, cell_name),
                                              self.control)
            if self.clock.following:
                self._clock_reports = session.declare_publisher(zenoh_keys.sim_clock_follower(cell_name, "manipulator"))
                self.clock.on_advanced = self._report_clock
                self._clock_samples = session.declare_subscriber(zenoh_keys.sim_clock(cell_name), self._on_sim_clock)
        self.clock.start()

    def stop(self) -> None:
        self.clock.stop()
        if self.sensors is not None:
            self.sensors.stop()
        for declared in (self._clock_samples, self._queryable):
            if declared is not None:
                declared.undeclare()
        for station in self.stations.values():
            station.stop()
        self.gripper.stop()
        self.ur.stop()
        self.bases.stop()

    def endpoints(self) -> dict:
        ur = {name: "%s:%d" % address for name, address in self.ur.endpoints().items()}
        mir = self.mir.endpoints()
        return {"mir_rest": mir["rest"], "mir_modbus": "%s:%d" % tuple(mir["modbus"]), "mir_user": self.cell.mir.user,
                "mir_password": self.mir_password, "ur_host": self.ur.config.host, "ur": ur,
                **self.gripper.endpoints(),
                "stations": {name: d.endpoints()[f"{name}_modbus"] for name, d in self.stations.items()},
                **({"mir_bases": self.bases.endpoints()} if self.cell.mir_bases else {})}

    # -------------------------------------------------------------------------------- the world

    def _couple(self, _period_s: float) -> None:
        docked = self.mir.docked_at()
        plugged = self.workpieces.plug_contacts if self.workpieces is not None else False
        charge_w = 0.0
        for name, position in self._chargers.items():
            model = self.stations[name].model
            through_plug = plugged and self.workpieces.charger == name
            model.set_robot_on_contacts((docked is not None and docked == position) or through_plug)
            if through_plug and model.current_a > 0:
                charge_w = self.cell.workpieces.plug.charge_power_w * model.current_a / max(model.current_limit_a, 1e-9)
        if self.workpieces is not None:
            self.mir.set_plug_charging(charge_w)

    def _publish_state(self, _period_s: float) -> None:
        if self._publisher is not None:
            self._publisher.put(json.dumps(self.state_dict()))

    def _on_sim_clock(self, sample) -> None:
        self.clock.follow(**json.loads(sample.payload.to_bytes()))

    def _report_clock(self) -> None:
        """The time reached, for the runner: on every tick in lockstep (it waits for it), else now and then."""
        wall_s = time.monotonic()
        if self.clock.followed["mode"] == "lockstep" or wall_s - self._clock_reported_wall_s >= CLOCK_HEARTBEAT_S:
            self._clock_reported_wall_s = wall_s
            self._clock_reports.put(json.dumps(self.clock.followed_time_reached()))

    def flange_in_world(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(base -> world, flange -> world, the flange's twist in the world: vx vy vz wx wy wz), as now."""
        base = self.mir.pose()
        state = self.mir.state_dict()
        controller = self.ur.controller
        with controller.lock:
            q, qd = controller.arm.q.copy(), controller.arm.qd.copy()
        base_to_world = floor_matrix(base.x_m, base.y_m, base.heading_rad)
        arm_base = base_to_world @ self._arm_mount
        flange = arm_base @ joint_frames(q)[-1]
        arm_twist = jacobian(q) @ qd
        w_base = np.array([0.0, 0.0, state["angular_rad_s"]])
        v_base = state["linear_m_s"] * base_to_world[:3, 0]
        v = arm_base[:3, :3] @ arm_twist[:3] + v_base + np.cross(w_base, flange[:3, 3] - base_to_world[:3, 3])
        return base_to_world, flange, np.concatenate([v, arm_base[:3, :3] @ arm_twist[3:] + w_base])

    def state_dict(self) -> dict:
        base = self.mir.pose()
        return {"mir": self.mir.state_dict(), "ur": {**self.ur.state_dict(),
                                                    "tcp_pose_world": list(self.ur.tcp_pose_in_world(base.x_m, base.y_m,
                                                                                           base.heading_rad))},
                "gripper": self.gripper.model.state_dict(), "vacuum": self.vacuum.state_dict(),
                "stations": {name: d.model.state_dict() for name, d in self.stations.items()},
                "clock": self.clock.state_dict(),
                **({"vision": self.sensors.truth()} if self.sensors is not None else {}),
                **({"laser": self.scanners.truth()} if self.scanners is not None else {}),
                **({"workpieces": self.workpieces.state_dict()} if self.workpieces is not None else {}),
                **({"mir_bases": self.bases.state_dict()} if self.cell.mir_bases else {}),
                "floor": self.bases.floor_state()}

    def inject_fault(self, fault: dict) -> None:
        """kinds: mir_estop (active), mir_block_path (x_min_m, y_min_m, x_max_m, y_max_m), mir_clear_path,
        mir_localization_lost, mir_reboot (boot_time_s) (each on "base": a [[mir_base]]'s name, default the [mir]
        base), ur_protective_stop (reason), ur_estop (active),
        gripper_fault (code, a Robotiq gFLT value), gripper_object (width_m, or none to take it away),
        vacuum_part (part: an id, or none), station_fault (station, name), laser_lid (station, closed),
        station_tray (station, present); vacuum_lost, lid_stuck (stuck) (sim_bridge/workpieces/); and the sensors' (sim_bridge/sensors/devices.py): sensor_lighting,
        sensor_rate, sensor_dropout, tof_ambient."""
        kind = fault.get("kind")
        mir = self.bases.emulator(fault.get("base")) if str(kind).startswith("mir_") else self.mir
        if kind == "mir_estop":
            mir.set_emergency_stop(bool(fault["active"]))
        elif kind == "mir_block_path":
            mir.block_path(*(float(fault[k]) for k in ("x_min_m", "y_min_m", "x_max_m", "y_max_m")))
        elif kind == "mir_clear_path":
            mir.clear_blockages()
        elif kind == "mir_localization_lost":
            mir.fail_localization()
        elif kind == "mir_reboot":
            mir.reboot(float(fault.get("boot_time_s", 5.0)))
        elif kind == "ur_protective_stop":
            self.ur.protective_stop(str(fault.get("reason", "collision")))
        elif kind == "ur_estop":
            self.ur.emergency_stop(bool(fault["active"]))
        elif kind == "gripper_fault":
            self.gripper.model.inject_fault(GripperFault(int(fault["code"])))
        elif kind == "gripper_object":
            width = fault.get("width_m")
            self.gripper.model.place_object(float(width)) if width is not None else self.gripper.model.remove_object()
        elif kind == "vacuum_part":
            part = fault.get("part")
            self.vacuum.place_part_under_cup(str(part)) if part is not None else self.vacuum.clear_part_under_cup()
        elif kind in ("station_fault", "laser_lid", "station_tray"):
            model = self.stations[fault["station"]].model
            if kind == "station_fault":
                model.fault(str(fault["name"]))
            elif kind == "laser_lid":
                model.set_lid_closed(bool(fault["closed"]))
            else:
                model.set_part_in_tray(bool(fault["present"]))
        elif kind in ("vacuum_lost", "lid_stuck") and self.workpieces is not None:
            self.workpieces.inject(kind, fault)
        elif kind in ("sensor_lighting", "sensor_rate", "sensor_dropout", "tof_ambient") and self.sensors is not None:
            self.sensors.inject_fault(fault)
        else:
            raise ValueError(f"unknown manipulator fault kind {kind!r}")

    def control(self, verb: str, params: dict, payload: bytes = b"") -> dict:
        """The manipulator's control verbs: fault (payload: see inject_fault), state, human (payload: a
        [[human_walk]] table as JSON: add a person, or replace the one of that name), human_remove
        (payload {"name": ...}) and floor_afresh (the closest gaps measured from now on)."""
        if verb == "fault":
            self.inject_fault(parse_json(payload or b"{}"))
            return {"ok": True}
        if verb in ("human", "human_remove"):
            if not payload:
                raise ValueError(f"{verb} needs a JSON payload: " + ('a [[human_walk]] table, e.g. {"name": "visitor", '
                                 '"waypoints": [[9.0, 3.0], [9.0, 6.0]], "speed_m_s": 1.0}' if verb == "human"
                                                                      else '{"name": "visitor"}'))
            try:
                request = parse_json(payload)
            except json.JSONDecodeError as error:
                raise ValueError(f"{verb}: the payload is not JSON ({error})") from None
            if verb == "human":
                return {"ok": True, "human": self.bases.place_human(request)}
            if not isinstance(request, dict) or not isinstance(request.get("name"), str):
                raise ValueError('human_remove takes {"name": "<a person on the floor>"}')
            self.bases.humans.remove(request["name"])
            return {"ok": True}
        if verb == "state":
            return {"ok": True, **self.state_dict()}
        if verb == "floor_afresh":
            self.bases.measure_afresh()
            return {"ok": True}
        raise ValueError(f"unknown control verb {verb!r}")


def main(argv: list[str] | None = None) -> int:
    """Serves the cell's manipulator and stations until stdin closes (or SIGTERM); prints the
    endpoints as one JSON line first."""
    import signal

    import zenoh

    parser = argparse.ArgumentParser(prog="python -m floorloop.sim_bridge.manipulator", description=main.__doc__)
    parser.add_argument("cell", nargs="?", default=str(DEFAULT_CELL))
    parser.add_argument("--ports", choices=("cell", "any"), default="cell")
    parser.add_argument("--zenoh", action="append", default=[], help="zenoh endpoint to connect to")
    parser.add_argument("--name", help="the cell's name in zenoh keys (default: the file's stem)")
    parser.add_argument("--secrets", help="the secrets file with this process's zenoh identity (a cell with [zenoh])")
    parser.add_argument("--no-sensors", action="store_true", help="do not render the wrist and ToF cameras")
    parser.add_argument("--follow-sim-clock", action="store_true",
                        help="step the devices on the sim runner's clock (zenoh), not in real time")
    args = parser.parse_args(argv)
    description = load_cell(args.cell)
    if description.mir is None:
        print(json.dumps({}), flush=True)
        return 0
    if args.follow_sim_clock and not args.zenoh:
        parser.error("--follow-sim-clock needs --zenoh (the runner's clock comes over zenoh)")
    secrets = load_zenoh_secrets(args.secrets) if description.zenoh is not None else None
    session = zenoh.open(zenoh_config(connect=args.zenoh, security=description.zenoh, secrets=secrets)) if args.zenoh else None
    cell = ManipulatorCell(description, args.ports, args.follow_sim_clock, sensors=not args.no_sensors)
    cell.start(session, args.name or description.name)
    print(json.dumps(cell.endpoints()), flush=True)
    done = threading.Event()
    for signal_number in (signal.SIGTERM, signal.SIGINT):  # Ctrl-C reaches the whole process group
        signal.signal(signal_number, lambda *_: done.set())
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    while not done.wait(0.2):
        pass
    cell.stop()
    if session is not None:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
