"""`floorloop cell name-tags --sheets N` and `floorloop cell charge --trials N`: the mobile manipulator's
workflows (host/manipulation/) on a cell, emulated (--sim) or real, printing each step with its duration
(on the cell's clock: the UR controller's) and a result table.

Without --sim the workflows drive the cell's own devices at the cell file's addresses (the MiR's password
from the secrets file, the wrist and ToF cameras' frames from the zenoh network at --zenoh) and report
what the devices say (each step's check, its duration on the arm's clock); the placement errors need a
ruler there, so they are the emulated runs' figures only, as are the injected faults.

With --sim the manipulator's emulator (`python -m floorloop.sim_bridge.manipulator`: the MiR, the UR5e,
the gripper, the stations and the workpieces, on a real-time clock of its own, without the robots'
arena and its overhead cameras) runs in its own process on free loopback ports; the host reaches it
through its devices' interfaces and, for the measurements only, its zenoh state (the emulator's truth:
where the printed marks and cut holes are on each sheet, where the plug is, where the base stands),
as a ruler and a tape would measure them. Faults are injected through its control key.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellDescription, CellFileError, load_cell
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.host.drivers.errors import DeviceError
from floorloop.host.logs import current_level
from floorloop.host.manipulation.devices import Manipulator, connect_manipulator
from floorloop.host.manipulation.people_watch import PeopleWatch
from floorloop.host.manipulation.workflow import Progress, WorkflowError, WorkflowRun
from floorloop.host.recording import Recorder
from floorloop.host.secrets import SecretsError, load_secrets
from floorloop.tools.cell_session import free_port, zenoh_client

log = logging.getLogger(__name__)


@dataclass
class EmulatedManipulator:
    session: zenoh.Session
    endpoints: dict
    cell: CellDescription
    process: subprocess.Popen = field(repr=False)
    endpoint: str = ""  # the zenoh network's, which session listens on

    def _query(self, verb: str, payload: dict | None = None) -> dict:
        options = {"payload": json.dumps(payload)} if payload is not None else {}
        for reply in self.session.get(zenoh_keys.manipulator_control(self.cell.name, verb), timeout=5.0, **options):
            if reply.ok is None:
                raise RuntimeError(f"manipulator {verb}: {reply.err.payload.to_string()}")
            answer = json.loads(reply.ok.payload.to_bytes())
            if not answer.get("ok"):
                raise RuntimeError(f"manipulator {verb}: {answer.get('error')}")
            return answer
        raise RuntimeError(f"no answer from the manipulator's {verb}")

    def truth(self) -> dict:
        return self._query("state")

    def inject(self, fault: dict) -> None:
        self._query("fault", fault)

    def place_person(self, walk: dict) -> None:
        """A person on the floor: a [[human_walk]] table (name, waypoints, speed_m_s, loop, ...)."""
        self._query("human", walk)

    def remove_person(self, name: str) -> None:
        self._query("human_remove", {"name": name})

    def measure_floor_afresh(self) -> None:
        """The emulator's closest gaps from now on."""
        self._query("floor_afresh")


@contextlib.contextmanager
def emulated_manipulator(cell_file: Path = DEFAULT_CELL, edit=None, sensors: bool = True
                         ) -> Iterator[EmulatedManipulator]:
    """The manipulator's emulator on free ports; edit(text) -> text changes the cell file's copy first."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(scratch) / Path(cell_file).name
        text = Path(cell_file).read_text()
        copy.write_text(edit(text) if edit else text)
        cell = load_cell(copy)
        session = zenoh.open(zenoh_config(listen=[endpoint]))
        command = [sys.executable, "-m", "floorloop.sim_bridge.manipulator", str(copy), "--ports", "any",
                   "--zenoh", endpoint] + ([] if sensors else ["--no-sensors"])
        process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            line = process.stdout.readline()
            if not line:
                raise RuntimeError(f"the manipulator emulator exited with {process.wait()}")
            yield EmulatedManipulator(session, json.loads(line), cell, process, endpoint)
        finally:
            process.stdin.close()
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.terminate()
                process.wait(timeout=10)
            session.close()


@contextlib.contextmanager
def cell_manipulator(cell_file: Path, secrets: str | None, endpoint: str
                     ) -> Iterator[tuple[Manipulator, zenoh.Session]]:
    """A real cell's drivers at its cell file's addresses and a zenoh client of its network (the cameras)."""
    cell = load_cell(cell_file)
    _, password = load_secrets(secrets).mir_credentials()
    session = zenoh_client(endpoint, cell, secrets)
    try:
        m = connect_manipulator(cell, mir_password=password)
        try:
            yield m, session
        finally:
            m.close()
    finally:
        session.close()


def printer(prefix: str = ""):
    """A progress listener that prints each finished step with its duration."""
    def show(p: Progress) -> None:
        if p.status in ("ok", "failed", "refused", "retry", "aborted"):
            print(f"  {prefix}{p.step:34s} {p.status:8s} {p.message}", flush=True)
    return show


def prepared(m: Manipulator) -> None:
    m.ur.power_on()
    m.gripper.activate()


def watch_people(m: Manipulator, session: zenoh.Session) -> None:
    """The MiR's scanners watched for people (the base drives round them, the arm stops for them), the
    operator's messages printed; a cell without [[laser_scanner]] runs without (said once)."""
    m.on_message = lambda text: print(f"  operator: {text}", flush=True)
    if not m.cell.laser.scanners:
        print(f"cell {m.cell.name} has no [[laser_scanner]]: the host does not watch for people", flush=True)
        return
    m.people = PeopleWatch(session, m.cell)


def run_workflow(name: str, workflow, m: Manipulator, recorder, prefix: str = "", on_progress=None) -> WorkflowRun:
    run = WorkflowRun(name, workflow.steps(), m.sim_time_s, workflow.abort, recorder, on_progress or printer(prefix))
    try:
        run.run()
    except WorkflowError as error:
        print(f"  {prefix}{error}", flush=True)
    return run


def step_table(runs: list[WorkflowRun]) -> str:
    """Per step: runs, ok, mean and max duration (s), so the slow step is visible."""
    rows: dict[str, list] = {}
    for run in runs:
        for result in run.steps_done:
            rows.setdefault(result.step, []).append(result)
    lines = [f"  {'step':34s} {'runs':>5s} {'ok':>4s} {'mean s':>7s} {'max s':>6s}"]
    for step, results in rows.items():
        durations = [r.sim_duration_s for r in results]
        lines.append(f"  {step:34s} {len(results):5d} {sum(r.status == 'ok' for r in results):4d} "
                     f"{np.mean(durations):7.1f} {np.max(durations):6.1f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop cell", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="workflow", required=True)
    for name, help_text in (("name-tags", "print and cut name-tag sheets"), ("charge", "plug-in charging trials")):
        p = sub.add_parser(name, help=help_text)
        p.add_argument("cell", nargs="?", default=str(DEFAULT_CELL))
        p.add_argument("--sim", action="store_true", help="on the emulated manipulator (else the cell's devices)")
        p.add_argument("--secrets", help="the secrets file (the MiR's password) of a real cell")
        p.add_argument("--zenoh", default="tcp/127.0.0.1:7447", help="where a real cell's camera frames are")
        p.add_argument("--out", type=Path, help="folder for the recording and the plots")
        p.add_argument("--seed", type=int, default=1, help="the parking noise's")
        if name == "name-tags":
            p.add_argument("--faults", action="store_true", help="then one sheet per fault, each injected once")
            p.add_argument("--sheets", type=int, default=1)
            p.add_argument("--tags", type=int, help="tags per sheet (default: the cell file's)")
        else:
            p.add_argument("--trials", type=int, default=3)
            p.add_argument("--noise-m", type=float, default=0.03, help="base parking noise, at most (m)")
            p.add_argument("--noise-rad", type=float, default=math.radians(2), help="at most (rad)")
    args = parser.parse_args(argv)
    if not args.sim and getattr(args, "faults", False):
        print("floorloop cell: --faults injects faults into the emulator: it needs --sim", file=sys.stderr)
        return 2
    import importlib  # the two runners, one module each (they import this one)
    runner = importlib.import_module("floorloop.tools." + ("cell_name_tags" if args.workflow == "name-tags"
                                                           else "cell_charging")).run
    out = args.out or Path(tempfile.mkdtemp(prefix="floorloop-cell-"))
    out.mkdir(parents=True, exist_ok=True)
    try:
        with Recorder(out / f"{args.workflow}.jsonl", overwrite=True) as recorder:
            ok = runner(args, out, recorder)
    except (CellFileError, SecretsError, DeviceError, OSError) as error:
        print(f"floorloop cell: {error}", file=sys.stderr)
        return 2
    print(f"recording and plots in {out}")
    return 0 if ok else 1


__all__ = ["emulated_manipulator", "cell_manipulator", "connect_manipulator", "current_level", "run_workflow", "step_table",
           "watch_people", "main"]
