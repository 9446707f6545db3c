"""floorloop sim: start the emulated cell and print its endpoints; Ctrl-C stops it.

    floorloop sim [CELL] [--json] [--clock realtime|lockstep] [--speed F] [--faults FILE] [--ports cell|any]
                  [--no-cameras | --cameras NAMES] [--no-manipulator] [--robots IDS --shard NAME] [--listen E] [--connect E]
                  [--flash-dir DIR]

Besides the robots and cameras it starts the cell's mobile manipulator and stations (MiR, UR5e, gripper,
workstations: sim_bridge/manipulator.py) in a process of their own, and prints their endpoints too.

With --robots it runs one shard of the cell: only those robots (e.g. 0-14), its sim/ zenoh keys
under the shard's name; the cell's other shards, on the same zenoh network, run the rest, and
each takes the others' robots as moving obstacles (and shows them in its cameras, if it has any).
--cameras renders only some of the cell's cameras (e.g. cam0), so shards can share the rendering.
--listen and --connect (repeatable) replace the cell's [sim] zenoh endpoints, so shards of one
cell file listen apart (under the cell file's rules: listen on loopback unless [zenoh] has tls). A cell with [zenoh] security needs --secrets FILE: this process's zenoh
identity (certificates, user and password; docs/deploying.md), which the manipulator process uses too.

Each robot's console pty is also its ESP8266 serial bootloader once the fault {"kind": "bootloader",
"robot_id": N} resets it into it (a pty has no DTR/RTS): esptool flashes it with --before no-reset,
and --after soft-reset runs the new image. Each robot serves OTA updates (espota) at its `ota` endpoint.

A fault script is TOML: [[fault]] entries with at_s, kind and robot_id (camera for camera faults),
plus the kind's fields (see World.inject_fault), e.g.
    [[fault]] at_s = 5.0  kind = "link_cut"  robot_id = 1  duration_s = 2.0
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import subprocess
import sys
import threading
import tomllib

import zenoh

from floorloop.cells.checks import Invalid, check_cell
from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.cells.secrets_file import load_zenoh_secrets
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.sim_bridge.emulated_secrets import sim_robot_key
from floorloop.sim_bridge.robots.world import World
from floorloop.sim_bridge.runner import SimRunner


def load_fault_script(path: str) -> list[dict]:
    with open(path, "rb") as f:
        faults = tomllib.load(f).get("fault", [])
    for fault in faults:
        device = "camera" if str(fault.get("kind", "")).startswith("camera_") else "robot_id"
        if not {"at_s", "kind", device} <= set(fault):
            raise ValueError(f"{path}: every [[fault]] needs at_s, kind and {device}: {fault}")
    return faults


def parse_ids(text: str) -> list[int]:
    """Robot ids from "0-14,20": ids and inclusive ranges, comma-separated."""
    ids = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        ids += range(int(low), int(high or low) + 1)
    return ids


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cell", nargs="?", default=str(DEFAULT_CELL))
    parser.add_argument("--json", action="store_true", help="print the endpoints as one JSON object")
    parser.add_argument("--clock", choices=("realtime", "lockstep"), help="overrides the cell's [sim] clock")
    parser.add_argument("--speed", type=float, default=1.0, help="real-time speed factor")
    parser.add_argument("--faults", help="a fault script (TOML)")
    parser.add_argument("--no-cameras", action="store_true", help="do not render the cameras")
    parser.add_argument("--cameras", help="render only these of the cell's cameras (names, comma-separated)")
    parser.add_argument("--ports", choices=("cell", "any"), default="cell",
                        help="device ports from the cell, or any free loopback ports")
    parser.add_argument("--robots", help="run only these robots of the cell (ids and ranges, e.g. 0-14,20): a shard")
    parser.add_argument("--shard", help="the shard's name in its sim/ zenoh keys (default: the cell's name)")
    parser.add_argument("--listen", action="append", help="a zenoh endpoint to listen on, instead of the cell's")
    parser.add_argument("--connect", action="append", help="a zenoh endpoint to connect to, instead of the cell's")
    parser.add_argument("--secrets", help="the secrets file with this process's zenoh identity (a cell with [zenoh])")
    parser.add_argument("--flash-dir", help="keep each robot's emulated flash chip here (robot-<id>.flash); "
                        "default: a scratch folder removed at exit")
    parser.add_argument("--no-manipulator", action="store_true",
                        help="do not emulate the MiR, the UR5e, the gripper and the stations")
    args = parser.parse_args(argv)
    try:
        cell = load_cell(args.cell)
        faults = load_fault_script(args.faults) if args.faults else []
        robot_ids = [cell.robot(i).id for i in parse_ids(args.robots)] if args.robots else None
        if args.cameras:
            cell = dataclasses.replace(cell, cameras=tuple(cell.camera(name) for name in args.cameras.split(",")))
        if args.listen is not None or args.connect is not None:
            cell = dataclasses.replace(cell, sim=dataclasses.replace(
                cell.sim, zenoh_listen=tuple(args.listen or ()), zenoh_connect=tuple(args.connect or ())))
            check_cell(cell)  # the cell file's rules hold for these too: loopback unless [zenoh] tls
    except Invalid as error:
        print(f"floorloop sim: --listen/--connect: {error.key} {error.reason}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError) as error:  # a CellFileError, a bad fault script, an unknown robot id
        print(f"floorloop sim: {error}", file=sys.stderr)
        return 2
    try:
        config = zenoh_config(cell.sim.zenoh_listen, cell.sim.zenoh_connect, cell.zenoh,
                              load_zenoh_secrets(args.secrets) if cell.zenoh is not None else None)
    except (OSError, ValueError) as error:  # an unreadable secrets file, or one without the cell's zenoh identity
        print(f"floorloop sim: {error}", file=sys.stderr)
        return 2
    session = zenoh.open(config)
    world = World(cell, ports=args.ports, serial=True, robot_ids=robot_ids, flash_dir=args.flash_dir)
    for fault in faults:
        world.schedule_fault(fault.pop("at_s"), fault)
    runner = SimRunner(world, cell.name, clock=args.clock or cell.sim.clock, speed_factor=args.speed, shard=args.shard,
                       session=session, cameras=not args.no_cameras)
    # The emulated robots' keys are test keys derived from the cell (not secrets): hosts of the
    # emulated cell need them as a deployment's hosts need the secrets file.
    endpoints = {**runner.endpoints(), "zenoh": list(cell.sim.zenoh_listen),
                 "robot_keys": {str(rid): sim_robot_key(cell, rid).hex() for rid in world.robots}}
    manipulator = None
    if not args.no_manipulator:
        # Its own process: the UR controller's 500 Hz must not share an interpreter with the robots.
        # Its devices follow the runner's clock over zenoh, so pause, step and speed reach them.
        zenoh_args = [arg for e in cell.sim.zenoh_listen for arg in ("--zenoh", e)]
        manipulator = subprocess.Popen(
            [sys.executable, "-m", "floorloop.sim_bridge.manipulator", args.cell, "--ports", args.ports,
             "--name", runner.cell_name] + zenoh_args + (["--follow-sim-clock"] if zenoh_args else [])
            + (["--secrets", args.secrets] if args.secrets else []) + (["--no-sensors"] if args.no_cameras else []),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = manipulator.stdout.readline()
        if not line:
            print(f"floorloop sim: the manipulator emulator exited with {manipulator.wait()}", file=sys.stderr)
            runner.stop()
            world.close()
            session.close()
            return 1
        endpoints["manipulator"] = json.loads(line)
    if args.json:
        print(json.dumps(endpoints), flush=True)
    else:
        print(f"floorloop sim: cell {args.cell}, clock {runner.clock}, zenoh {', '.join(cell.sim.zenoh_listen)}")
        for robot_id, address in endpoints["robots"].items():
            print(f"  robot {robot_id}: udp {address}, console {endpoints['consoles'][robot_id]}, "
                  f"OTA {endpoints['ota'].get(robot_id)}")
        print(f"  CAN bus: slcan adapter on {endpoints['can_slcan']} (python-can interface 'slcan')")
        print(f"  state {endpoints['state_key']}, events {endpoints['events_key']}, control {endpoints['control_key']}")
        for name, key in endpoints["cameras"].items():
            print(f"  camera {name}: {key}")
        devices = endpoints.get("manipulator") or {}
        if devices:
            print(f"  MiR: REST {devices['mir_rest']} (user {devices['mir_user']}, password {devices['mir_password']}), "
                  f"Modbus TCP {devices['mir_modbus']}")
            for name, base in devices.get("mir_bases", {}).items():  # [[mir_base]]: same user and password
                print(f"  MiR {name}: REST {base['rest']}, Modbus TCP {base['modbus']}")
            print(f"  UR5e: {devices['ur_host']} (RTDE 30004, dashboard 29999, scripts 30001-30003)")
            print(f"  Robotiq 2F-85: Modbus RTU on {devices['gripper_serial']}, URCap socket {devices['gripper_urcap']}")
            for name, address in devices["stations"].items():
                print(f"  station {name}: Modbus TCP {address}")
        print("Ctrl-C stops it.", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    runner.start()
    while not stop.wait(0.2):  # a timed wait, so the signal handler always gets to run
        pass
    runner.stop()
    if manipulator is not None:
        manipulator.stdin.close()
        try:
            manipulator.wait(timeout=20)
        except subprocess.TimeoutExpired:
            manipulator.kill()
    world.close()
    session.close()
    return 0
