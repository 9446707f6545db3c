"""`floorloop mir URL COMMAND`: a MiR base from the command line, over its REST API.

    floorloop mir http://192.168.12.20 status
    floorloop mir http://192.168.12.20 missions
    floorloop mir http://192.168.12.20 queue rmf_move --param X=3.0 --param Y=1.5 [--no-wait]
    floorloop mir http://192.168.12.20 move Station_A
    floorloop mir http://192.168.12.20 dock [--charger Charger_1] [--until-percent 90]
    floorloop mir http://192.168.12.20 pause|continue|clear-error
    floorloop mir --cell my_cell.toml mir_b status     # a base by its name in the cell file

With --cell, the robot is named: "mir" is the [mir] base, any other name a [[mir_base]] entry's
(cells/mir_bases.py); its REST address comes from the cell file.

The user and password come from the secrets file ([mir] user/password) or FLOORLOOP_MIR_USER /
FLOORLOOP_MIR_PASSWORD. Exit status 0 on success, 1 if the robot refused or a mission aborted,
2 on bad arguments or missing credentials.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from floorloop.cells.description import CellFileError, load_cell
from floorloop.cells.mir_bases import mir_base
from floorloop.host.drivers.mir import MirClient, MirError, MirStatus
from floorloop.host.secrets import SecretsError, load_secrets


def _value(text: str):
    """--param values are JSON where they parse (numbers, true, null), else strings (guids, names)."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def _print_status(s: MirStatus) -> None:
    print(f"state      {s.state_id} {s.state_text}")
    print(f"mission    {s.mission_text}" + (f" (queue id {s.mission_queue_id})" if s.mission_queue_id is not None else ""))
    print(f"battery    {s.battery_percent:.1f} % ({s.battery_time_remaining_s / 3600:.1f} h left)")
    print(f"position   x {s.x_m:.3f} m  y {s.y_m:.3f} m  heading {math.degrees(s.heading_rad):.1f} deg")
    print(f"velocity   {s.linear_m_s:.2f} m/s  {math.degrees(s.angular_rad_s):.1f} deg/s")
    for e in s.errors:
        print(f"error      {e.module} {e.code}: {e.description}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop mir", description="Drive a MiR base over its REST API.")
    parser.add_argument("url", help="the robot, e.g. http://192.168.12.20 (the /api/v2.0.0 prefix is added), "
                                    "or with --cell a base's name in the cell file (mir, or a [[mir_base]] name)")
    parser.add_argument("--cell", help="cell file: URL is then a MiR base's name, its address from the file")
    parser.add_argument("--secrets", help="secrets file with [mir] user and password")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for a mission (default 300)")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("status", help="state, mission text, battery, position, errors")
    commands.add_parser("missions", help="the robot's missions")
    queue = commands.add_parser("queue", help="queue a mission by name and wait until it is Done")
    queue.add_argument("mission")
    queue.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="a mission variable")
    queue.add_argument("--no-wait", action="store_true", help="print the queue id and return")
    move = commands.add_parser("move", help="drive to a named position")
    move.add_argument("position")
    dock = commands.add_parser("dock", help="drive to a charger, dock and charge")
    dock.add_argument("--charger", help="the charging station's name (default: the robot's first)")
    dock.add_argument("--until-percent", type=float, help="wait until the battery is charged this far")
    commands.add_parser("pause", help="pause the robot")
    commands.add_parser("continue", help="continue (Ready)")
    commands.add_parser("clear-error", help="clear the robot's errors (it then waits in Pause)")
    args = parser.parse_args(argv)

    parameters = {}
    for item in getattr(args, "param", []):
        name, sep, text = item.partition("=")
        if not sep or not name:
            parser.error(f"--param {item!r}: expected NAME=VALUE")
        parameters[name] = _value(text)
    url = args.url
    if args.cell:
        try:
            url = mir_base(load_cell(args.cell), args.url).rest_url
        except (CellFileError, KeyError) as error:
            print(f"floorloop mir: {error.args[0] if isinstance(error, KeyError) else error}", file=sys.stderr)
            return 2
    try:
        user, password = load_secrets(args.secrets).mir_credentials()
    except (SecretsError, OSError) as error:
        print(f"floorloop mir: {error}", file=sys.stderr)
        return 2
    try:
        with MirClient(url, user, password) as mir:
            if args.command == "status":
                _print_status(mir.status())
            elif args.command == "missions":
                for mission in mir.missions():
                    print(f"{mission.guid}  {mission.name}")
            elif args.command == "queue":
                queue_id = mir.queue_mission(args.mission, parameters)
                if args.no_wait:
                    print(queue_id)
                else:
                    entry = mir.wait_for_mission(queue_id, args.timeout)
                    print(f"mission queue entry {entry.id}: {entry.state}")
            elif args.command == "move":
                entry = mir.move_to(args.position, args.timeout)
                print(f"at {args.position} (mission queue entry {entry.id} {entry.state})")
            elif args.command == "dock":
                entry = mir.dock_and_charge(args.charger, args.until_percent, args.timeout)
                print(f"charging (mission queue entry {entry.id} {entry.state}), battery {mir.status().battery_percent:.1f} %")
            else:
                action = {"pause": mir.pause, "continue": mir.resume, "clear-error": mir.clear_error}[args.command]
                _print_status(action())
    except MirError as error:
        print(f"floorloop mir: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
