"""floorloop run: the host controller of a cell, against real robots and cameras or the emulated cell.

    floorloop run [CELL] [--sim] [--zenoh ENDPOINT] [--secrets FILE] [--calibration DIR] [--record FILE]
                  [--do COMMAND]... [--ui [--listen HOST:PORT] ...]

Real cell: robots at the cell file's addresses with keys from the secrets file (or the environment),
camera frames from zenoh at ENDPOINT. --sim starts the emulated cell instead and uses its endpoints.
Commands, from --do (in order; then the program exits) or typed at the prompt:
    go R T          send robot R to target T
    all [T ...]     every robot to the targets given (default: the first targets of the cell), at once,
                    with the optimal assignment
    seq [T ...]     the same, one robot after the other (the reference's mode)
    stop            stop every robot (ends the running missions)
    estop           emergency stop of every robot (latched on each robot)
    clear           clear the e-stop
    status          robot poses, battery, link (true at idle too: the drivers are serviced between missions)
    idle S          wait S seconds once the running missions have ended
    arm on          power the manipulator's arm on (brakes released) and activate its gripper
    name-tags [N]   the name-tag workflow (host/manipulation/name_tags.py) on N sheets (default 1)
    charge          the charging workflow (host/manipulation/charging.py)
    quit
A status line per robot is printed every --status-period seconds while missions run. The workflows run
beside the robots' missions, one at a time, each step printed as it ends; stop and estop also abort
a running workflow (after the move under way: its safe abort then puts the arm and what it holds away).
They need the cell's mobile manipulator ([mir], [ur], [gripper]; not with --no-manipulator), with the
MiR's scanners watched for people and the wrist and ToF cameras, as `floorloop cell` runs them.
--ui serves the operator's web interface instead of the prompt (floorloop ui; docs/ui.md).
"""
from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from pathlib import Path

from floorloop.cells.description import DEFAULT_CELL, CellFileError, load_cell
from floorloop.cells.laser_specs import LOCAL_PLANNERS
from floorloop.host.drivers.errors import DeviceError
from floorloop.host.fleet.controller import FleetController, FleetMission, FleetSettings
from floorloop.host.manipulation.devices import connect_manipulator
from floorloop.host.manipulation.workflows import ArmCameras, WorkflowRegistry
from floorloop.host.recording import Recorder
from floorloop.host.secrets import SecretsError, load_secrets
from floorloop.host.ui.session import new_watch
from floorloop.host.vision.calibration import CalibrationError
from floorloop.tools.cell_session import emulated_cell, fleet_session, robot_drivers, zenoh_client
from floorloop.tools.cell_workflows import printer, watch_people
from floorloop.tools.experiments import record_meta
from floorloop.tools.ui import add_ui_arguments, serve


def status_lines(fleet: FleetController) -> list[str]:
    lines = []
    for robot_id, pose in fleet.poses().items():
        driver = fleet.drivers[robot_id]
        where = "not seen" if pose is None else f"x {pose[0]:6.3f} m  y {pose[1]:6.3f} m  heading {pose[2]:+5.2f} rad"
        battery = f"{driver.telemetry.battery_v:4.2f} V" if driver.telemetry is not None else "  -- V"
        rtt = driver.stats.median_rtt_s
        link = (f"{'up' if driver.connected else 'DOWN'}, loss {driver.stats.ping_loss:4.0%}, "
                f"rtt {rtt * 1000:5.1f} ms" if rtt is not None else "no round trip yet")
        lines.append(f"robot {robot_id}: {where}  battery {battery}  link {link}  firmware {driver.firmware_version}")
    return lines


class Operator:
    """Runs the operator's commands; missions run on a worker thread so stop and estop act at once."""

    def __init__(self, fleet: FleetController, status_period_s: float, workflows: WorkflowRegistry | None = None):
        self.fleet = fleet
        self.status_period_s = status_period_s
        self.workflows = workflows
        self._worker: threading.Thread | None = None
        self._pending_stop: str | None = None

    def busy(self) -> bool:
        return self._worker is not None and self._worker.is_alive()

    def wait(self) -> None:
        while self.busy():
            self._worker.join(self.status_period_s)
            if self.busy():
                print("\n".join(status_lines(self.fleet)), flush=True)
        running = self.workflows and self.workflows.running()
        if running:
            self.workflows.wait(running)
            self._report(running)

    def execute(self, line: str) -> bool:
        """False when the operator asked to quit."""
        words = line.split()
        if not words:
            return True
        verb, args = words[0], words[1:]
        if verb in ("stop", "estop"):
            self._halt(verb)
        elif verb == "quit":
            self._halt("stop")
            return False
        elif verb in ("arm", "name-tags", "charge"):
            self._manipulator(verb, args)
        elif self.busy():
            print("missions are running: wait, or stop them first")
        elif verb == "go" and len(args) == 2:
            self._start(lambda: self.fleet.run({int(args[0]): int(args[1])}))
        elif verb in ("all", "seq"):
            targets = [int(a) for a in args] or sorted(self.fleet.cell.target_positions_m)[:len(self.fleet.drivers)]
            assignment = self.fleet.assign(targets)
            print("assignment: " + ", ".join(f"robot {r} -> target {t}" for r, t in assignment.items()))
            run = self.fleet.run if verb == "all" else self.fleet.run_sequential
            self._start(lambda: run(assignment))
        elif verb == "clear":
            for driver in self.fleet.drivers.values():
                driver.clear_estop()
        elif verb == "status":
            print("\n".join(status_lines(self.fleet)))
        elif verb == "idle" and len(args) == 1:
            time.sleep(float(args[0]))
        else:
            print(f"unknown command {line!r}; commands: go R T, all [T ...], seq [T ...], stop, estop, clear, "
                  f"status, idle S, arm on, name-tags [N], charge, quit")
        return True

    def _manipulator(self, verb: str, args: list[str]) -> None:
        if self.workflows is None:
            print(f"{verb}: no manipulator connected")
            return
        m = self.workflows.manipulator
        try:
            if verb == "arm":
                if args != ["on"]:
                    raise ValueError("the command is: arm on")
                m.ur.power_on()
                m.gripper.activate()
                print("arm on, gripper activated", flush=True)
                return
            name, options = ("charging", {}) if verb == "charge" else ("name_tags", {"sheets": int(args[0]) if args else 1})
            self.workflows.start(name, **options)
            print(f"{name}: started", flush=True)
        except (DeviceError, RuntimeError, ValueError) as error:
            print(f"{verb}: {error}", flush=True)

    def _report(self, name: str) -> None:
        progress = self.workflows.progress(name)
        print(f"{name}: {progress['state']}" + (f" ({progress['error']})" if progress["error"] else ""), flush=True)

    def _start(self, missions) -> None:
        def work():
            try:
                for mission in missions():
                    print(describe(mission), flush=True)
            except (DeviceError, ValueError) as error:
                print(f"missions ended: {error}", flush=True)
            finally:
                halt, self._pending_stop = self._pending_stop, None
                (self.fleet.estop_all if halt == "estop" else self.fleet.stop_all)()
        self._worker = threading.Thread(target=work, daemon=True)
        self._worker.start()

    def _halt(self, how: str) -> None:
        running = self.workflows and self.workflows.running()
        if running:
            self.workflows.abort(running)
            self.workflows.wait(running)
            self._report(running)
        if self.busy():  # the worker owns the drivers: it stops the robots as it leaves
            self._pending_stop = how
            self.fleet.abort()
            self._worker.join()
        else:
            (self.fleet.estop_all if how == "estop" else self.fleet.stop_all)()
        print("every robot " + ("e-stopped" if how == "estop" else "stopped"), flush=True)


def describe(mission: FleetMission) -> str:
    took = f" in {mission.time_to_target_s:.1f} s" if mission.time_to_target_s is not None else ""
    return f"robot {mission.robot_id} -> {mission.label}: {mission.state}{took}" + (
        f" ({mission.reason})" if mission.reason else "")


def connect_workflows(cell, endpoints: dict | None, session, secrets_path: str | None, recorder) -> WorkflowRegistry | None:
    """The manipulator's workflows, when the cell has a mobile manipulator and it answers (else None, and why)."""
    if cell.mir is None or cell.ur is None or cell.gripper is None:
        return None
    try:
        if endpoints is not None:
            m = connect_manipulator(cell, endpoints["manipulator"])
        else:
            m = connect_manipulator(cell, None, load_secrets(secrets_path).mir_credentials()[1])
    except (DeviceError, OSError, RuntimeError, KeyError, TypeError, SecretsError) as error:
        print(f"manipulator: not connected ({error!r}): no workflows", flush=True)
        return None
    watch_people(m, session)
    return WorkflowRegistry(m, ArmCameras.open(session, cell), recorder, on_progress=printer("  "))


def operate(fleet: FleetController, commands: list[str] | None, status_period_s: float,
            workflows: WorkflowRegistry | None = None) -> None:
    operator = Operator(fleet, status_period_s, workflows)
    print("\n".join(status_lines(fleet)), flush=True)
    if commands is not None:
        for command in commands:
            print(f"> {command}", flush=True)
            if not operator.execute(command):
                return
            operator.wait()
        return
    for line in sys.stdin:
        if not operator.execute(line):
            return
    operator.execute("quit")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop run", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cell", nargs="?", default=str(DEFAULT_CELL))
    parser.add_argument("--sim", action="store_true", help="start the emulated cell and drive it")
    parser.add_argument("--zenoh", default="tcp/127.0.0.1:7447", help="where the camera frames are (real cell)")
    parser.add_argument("--secrets", help="the secrets file: the robots' keys, the host's zenoh identity (real cell)")
    parser.add_argument("--calibration", type=Path,
                        help="a folder of camera intrinsics (floorloop calibrate); default: the cell file's")
    parser.add_argument("--record", help="write the run to this JSON Lines file (floorloop plot draws it)")
    parser.add_argument("--do", action="append", help="a command to run (repeatable); without, read stdin")
    parser.add_argument("--status-period", type=float, default=2.0, help="seconds between status lines")
    parser.add_argument("--local-planner", choices=LOCAL_PLANNERS,
                        help="the fleet's local planner (default: the cell file's [fleet] local_planner)")
    add_ui_arguments(parser)
    args = parser.parse_args(argv)
    try:
        with contextlib.ExitStack() as stack:
            if args.sim:
                sim, cell_file = stack.enter_context(emulated_cell(args.cell))
                cell, session, endpoints = load_cell(cell_file), sim.session, sim.endpoints
            else:
                cell, endpoints = load_cell(args.cell), None
                session = zenoh_client(args.zenoh, cell, args.secrets)
                stack.callback(session.close)
            recorder = None
            if args.record:
                recorder = stack.enter_context(Recorder(args.record, overwrite=True))
                record_meta(recorder, cell, "parallel", {"command": "floorloop run"})
            drivers = robot_drivers(cell, endpoints, args.secrets)
            watch = new_watch(recorder) if args.ui else None  # the interface sees the missions through it
            fleet = stack.enter_context(fleet_session(cell, session, drivers, recorder=watch or recorder,
                                                      calibration_dir=args.calibration,
                                                      settings=FleetSettings(local_planner=args.local_planner)))
            print(f"cell {cell.name}: {len(drivers)} robots, cameras {sorted(fleet.perception)}", flush=True)
            if args.ui:
                serve(args, cell, fleet, watch, endpoints, session, sim if args.sim else None)
            else:
                workflows = (None if args.no_manipulator
                             else connect_workflows(cell, endpoints, session, args.secrets, recorder))
                if workflows is not None:
                    stack.callback(workflows.close)
                operate(fleet, args.do, args.status_period, workflows)
        return 0
    except (CalibrationError, CellFileError, SecretsError, DeviceError, OSError) as error:
        print(f"floorloop run: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
