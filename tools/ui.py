"""floorloop ui: the operator's web interface of a cell, real or emulated (`--sim`), served by the host.

    floorloop ui [CELL] [--sim] [--listen HOST:PORT] [--secrets FILE] [--results PATH] [--no-manipulator]
                 [--zenoh ENDPOINT] [--calibration DIR] [--record FILE] [--serve-for S]

It starts the host controller as `floorloop run` does (this is `floorloop run --ui`), connects the
manipulator's drivers when the cell has one, and serves the page on loopback (127.0.0.1:8765 by
default; port 0 picks a free one). It prints the page's URL with the access token: every command and
the live feed need it (FLOORLOOP_UI_TOKEN, the secrets file's [ui] token, or a new one each start).
The page and its API: docs/ui.md.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellDescription, load_cell
from floorloop.host.drivers.errors import DeviceError
from floorloop.host.drivers.gripper import RobotiqGripperDriver
from floorloop.host.drivers.mir import MirClient
from floorloop.host.drivers.station import connect_station
from floorloop.host.drivers.ur import UrDriver
from floorloop.host.fleet.controller import FleetController
from floorloop.host.manipulation.people_watch import PeopleWatch
from floorloop.host.manipulation.workflows import ArmCameras
from floorloop.host.secrets import load_secrets
from floorloop.host.ui.access import resolve_token
from floorloop.host.ui.events import EventLog
from floorloop.host.ui.manipulator import ManipulatorDevices
from floorloop.host.ui.session import DEFAULT_LISTEN, RunningUi, new_watch, parse_listen, serve_ui
from floorloop.tools.cell_session import EmulatedCell, emulated_cell, fleet_session, robot_drivers

DEFAULT_RESULTS = Path("demo-output")


def _listen(text: str) -> str:
    try:
        parse_listen(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def add_ui_arguments(parser) -> None:
    """The options `floorloop run --ui` and `floorloop ui` share."""
    parser.add_argument("--ui", action="store_true", help="serve the operator's web interface (floorloop ui)")
    parser.add_argument("--listen", default=DEFAULT_LISTEN, type=_listen, help=f"the interface's HOST:PORT (default {DEFAULT_LISTEN})")
    parser.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                        help="the experiments' recording, or a folder of them, whose table and plots the page shows")
    parser.add_argument("--no-manipulator", action="store_true", help="leave the MiR, the arm and the stations out")
    parser.add_argument("--serve-for", type=float, help="stop after this many seconds (default: at Ctrl-C)")


def connect_devices(cell: CellDescription, endpoints: dict | None, secrets_path: str | None,
                    events: EventLog, session=None) -> ManipulatorDevices:
    """The manipulator's and stations' drivers: at the emulator's endpoints, or at the cell file's
    addresses (the MiR's password from the secrets file). A device that does not answer is left out,
    and the event log says so. With the cell's zenoh session, a MiR whose cell has [[laser_scanner]]
    entries gets its people watched (the workflows go round them; the page draws them), and an arm its
    wrist and ToF cameras (the workflows localise and detect the stations with them)."""
    emulated = (endpoints or {}).get("manipulator") if endpoints is not None else None
    if endpoints is not None and not emulated:
        return ManipulatorDevices.empty()
    if cell.mir is None and cell.ur is None and cell.gripper is None and not cell.stations:
        return ManipulatorDevices.empty()
    devices = ManipulatorDevices()

    def attempt(what: str, connect):
        try:
            return connect()
        except (DeviceError, OSError, RuntimeError, ValueError) as error:
            events.add("manipulator", f"{what}: not connected ({error})", "error")
            return None

    if cell.mir is not None:
        def mir():
            if emulated:
                client = MirClient(emulated["mir_rest"], emulated["mir_user"], emulated["mir_password"])
            else:
                user, password = load_secrets(secrets_path).mir_credentials()
                client = MirClient(cell.mir.rest_url, user, password)
            client.connect()
            return client
        devices.mir = attempt("MiR", mir)
        if devices.mir is not None:
            devices.positions = [p.name for p in devices.mir.positions()]
            devices.chargers = [p.name for p in devices.mir.chargers()]
        if devices.mir is not None and session is not None and cell.laser.scanners:
            devices.people = PeopleWatch(session, cell)
    if cell.ur is not None:
        def ur():
            driver = UrDriver(emulated["ur_host"] if emulated else cell.ur.host)
            driver.connect()
            return driver
        devices.ur = attempt("UR5e", ur)
        if devices.ur is not None and session is not None:
            devices.cameras = ArmCameras.open(session, cell)
    if cell.gripper is not None:
        port = emulated.get("gripper_serial") if emulated else cell.gripper.serial_link
        if port is None:
            events.add("manipulator", "gripper: no serial port in the cell file ([gripper] serial_link)", "warning")
        else:
            def gripper():
                driver = RobotiqGripperDriver(port, slave_id=cell.gripper.slave_id)
                driver.connect()
                return driver
            devices.gripper = attempt("gripper", gripper)
    for station in cell.stations:
        address = emulated["stations"].get(station.name) if emulated else station.modbus
        if address is None:
            continue
        host, _, port_text = address.rpartition(":")
        driver = attempt(f"station {station.name}", lambda: connect_station(host, int(port_text)))
        if driver is not None:
            devices.stations[station.name] = driver
    devices.__post_init__()  # a lock for every device now known
    return devices


def watch_emulator_events(sim, cell_name: str, events: EventLog):
    """The emulator's collisions and faults into the event log (an emulated cell only: a real one has
    no such reporter; its robots' fault bits are logged from their telemetry)."""
    def on_sample(sample):
        try:
            event = json.loads(sample.payload.to_bytes())
            kind = str(event.get("kind", "event"))
            robot = event.get("robot_id")
            detail = ", ".join(f"{k} {v}" for k, v in event.items() if k not in ("kind", "robot_id", "t_s"))
            events.add("collision" if kind == "collision" else "fault",
                       f"emulator: {kind}" + (f" of robot {robot}" if robot is not None else "") + (f" ({detail})" if detail else ""),
                       "error" if kind == "collision" else "warning", robot if isinstance(robot, int) else None)
        except (ValueError, TypeError, AttributeError):
            events.add("fault", "emulator: an event that does not parse", "warning")
    return sim.session.declare_subscriber(zenoh_keys.sim_events(cell_name), on_sample)


def announce(ui: RunningUi) -> None:
    print(f"operator's interface: {ui.url_with_token}", flush=True)
    print(f"access token: {ui.ctx.token} (every command and the live feed need it)", flush=True)


def serve(args, cell: CellDescription, fleet, watch, endpoints: dict | None, session, sim=None) -> None:
    """Serves the interface round a running fleet controller until --serve-for has passed, Ctrl-C or SIGTERM."""
    events = watch.events
    devices = (ManipulatorDevices.empty() if args.no_manipulator
               else connect_devices(cell, endpoints, args.secrets, events, session))
    subscriber = watch_emulator_events(sim, sim.cell_name, events) if sim is not None else None
    done = threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        with serve_ui(fleet, watch, resolve_token(args.secrets), args.listen, devices, args.results,
                      devices.people) as ui:
            announce(ui)
            try:
                done.wait(args.serve_for)
            except KeyboardInterrupt:
                pass
            ui.ctx.operator.stop()
            print("operator's interface stopped; every robot stopped", flush=True)
    finally:
        if subscriber is not None:
            subscriber.undeclare()
        devices.close()


@contextlib.contextmanager
def emulated_ui(cell_file: Path = DEFAULT_CELL, token: str | None = None, listen: str = "127.0.0.1:0",
                results: Path | None = None, manipulator: bool = True, cameras: bool = True,
                humans=None) -> Iterator[tuple[RunningUi, EmulatedCell, FleetController]]:
    """The emulated cell, its fleet controller and the interface on a free loopback port, as
    `floorloop ui --sim` runs them (the tests, the demo's screenshot and the benchmark use it); humans:
    the page's people (the MiR's scanners' people watch when None)."""
    with emulated_cell(cell_file, cameras=cameras) as (sim, cell_copy):
        cell = load_cell(cell_copy)
        watch = new_watch()
        with fleet_session(cell, sim.session, robot_drivers(cell, sim.endpoints), recorder=watch) as fleet:
            devices = (connect_devices(cell, sim.endpoints, None, watch.events, sim.session) if manipulator
                       else ManipulatorDevices.empty())
            subscriber = watch_emulator_events(sim, sim.cell_name, watch.events)
            try:
                with serve_ui(fleet, watch, token or resolve_token(), listen, devices, results,
                              humans or devices.people) as ui:
                    yield ui, sim, fleet
            finally:
                subscriber.undeclare()
                devices.close()


def main(argv: list[str] | None = None) -> int:
    from floorloop.tools import run  # run imports this module for --ui
    return run.main(list(sys.argv[1:] if argv is None else argv) + ["--ui"])


if __name__ == "__main__":
    sys.exit(main())
