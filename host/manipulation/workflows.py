"""The manipulator's workflows by name, for the callers that start them by name: `floorloop run`'s
prompt (WorkflowRegistry: one at a time, on its own thread, with progress and abort) and the operator's
interface (host/ui/workflows.py discovers `WORKFLOWS` here; docs/architecture.md).

    cameras = ArmCameras.open(session, cell)               # the wrist and ToF cameras (None: the cell has none)
    workflow = make_workflow("charging", m, cameras)       # a NameTags or Charging, options as keywords
    registry = WorkflowRegistry(manipulator, cameras)      # a host.manipulation.devices.Manipulator
    registry.names()                        # ["name_tags", "charging"]
    registry.start("name_tags", sheets=2)   # on its own thread; one workflow at a time
    registry.progress("name_tags")          # {"state", "step", "index", "total", "steps": [...], "error"}
    registry.abort("name_tags")             # stops after the move under way, then the safe abort

With cameras a workflow localises each station by its chessboard (the wrist camera) and detects it in
the ToF camera's clouds, as `floorloop cell` runs them; without, it takes the stations where the MiR's
localisation and the cell file put them.

For the operator interface each entry of WORKFLOWS is a callable given its devices (mir, ur, gripper,
stations, the cell, people and cameras) that returns an object with name, title, steps and
run(context): run() drives the engine and reports each step to context.step(i) as it starts, and
between steps context.check_abort() (raises to abort: the safe abort then runs).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

from floorloop.cells.description import CellDescription, load_cell
from floorloop.host.manipulation.charging import Charging, ChargingOptions
from floorloop.host.manipulation.detection import DepthCamera, detect_station
from floorloop.host.manipulation.devices import Manipulator
from floorloop.host.manipulation.localise import WristCamera, locate_by_board
from floorloop.host.manipulation.name_tags import NameTagOptions, NameTags
from floorloop.host.manipulation.workflow import Progress, WorkflowError, WorkflowRun

FACTORIES = {
    "name_tags": lambda m, options, localise, detect: NameTags(m, NameTagOptions(**options), localise, detect),
    "charging": lambda m, options, localise, detect: Charging(m, ChargingOptions(**options), localise, detect),
}


@dataclass
class ArmCameras:
    """The manipulator's wrist and ToF cameras, their frames over zenoh."""
    wrist: WristCamera
    tof: DepthCamera

    @classmethod
    def open(cls, session, cell: CellDescription) -> ArmCameras | None:
        if cell.wrist_camera is None or cell.tof_camera is None:
            return None
        return cls(WristCamera(session, cell.name), DepthCamera(session, cell.name))

    def close(self) -> None:
        self.wrist.close()
        self.tof.close()


def make_workflow(name: str, m: Manipulator, cameras: ArmCameras | None = None, **options):
    """The workflow name on m, its options (NameTagOptions', ChargingOptions' fields) as keywords."""
    if name not in FACTORIES:
        raise KeyError(f"no workflow {name!r} (known: {', '.join(FACTORIES)})")
    localise = detect = None
    if cameras is not None:
        def localise(station):
            return locate_by_board(m, station, cameras.wrist)

        def detect(station):
            return detect_station(m, station, cameras.tof)
    return FACTORIES[name](m, options, localise, detect)


@dataclass
class _Entry:
    run: WorkflowRun
    thread: threading.Thread
    last: Progress | None = None
    error: str = ""


@dataclass
class WorkflowRegistry:
    manipulator: Manipulator
    cameras: ArmCameras | None = None
    recorder: object = None
    on_progress: object = None  # called with every Progress too (a printer, for one)
    _runs: dict[str, _Entry] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def names(self) -> list[str]:
        return list(FACTORIES)

    def start(self, name: str, **options) -> WorkflowRun:
        with self._lock:
            if any(e.thread.is_alive() for e in self._runs.values()):
                raise RuntimeError("a workflow is running: abort it first")
            workflow = make_workflow(name, self.manipulator, self.cameras, **options)
            entry = _Entry(None, None)
            run = WorkflowRun(name, workflow.steps(), self.manipulator.sim_time_s, workflow.abort, self.recorder,
                              lambda p: self._progressed(entry, p))
            entry.run = run
            entry.thread = threading.Thread(target=self._work, args=(entry,), name=f"workflow-{name}", daemon=True)
            self._runs[name] = entry
            entry.thread.start()
            return run

    def _progressed(self, entry: _Entry, progress: Progress) -> None:
        entry.last = progress
        if self.on_progress is not None:
            self.on_progress(progress)

    def running(self) -> str | None:
        """The name of the workflow running now, or None."""
        return next((name for name, e in self._runs.items() if e.thread.is_alive()), None)

    def close(self) -> None:
        for closable in (self.manipulator, self.cameras):
            if closable is not None:
                closable.close()

    def _work(self, entry: _Entry) -> None:
        try:
            entry.run.run()
        except WorkflowError as error:
            entry.error = str(error)

    def abort(self, name: str) -> None:
        self._runs[name].run.request_abort()

    def wait(self, name: str, timeout_s: float | None = None) -> bool:
        entry = self._runs[name]
        entry.thread.join(timeout_s)
        return not entry.thread.is_alive()

    def progress(self, name: str) -> dict:
        entry = self._runs.get(name)
        if entry is None:
            return {"state": "not started"}
        last = entry.last
        return {"state": entry.run.state, "step": last.step if last else "", "index": last.index if last else -1,
                "total": len(entry.run.steps), "status": last.status if last else "", "error": entry.error,
                "steps": [r.to_dict() for r in entry.run.steps_done]}


class _UiWorkflow:
    """A workflow as host/ui/workflows.py runs it: its steps reported to the page's context."""

    def __init__(self, name: str, title: str, devices):
        self.name, self.title, self._devices = name, title, devices
        self._manipulator = None
        cell = getattr(devices, "cell", None)
        self._cell = cell if cell is not None else load_cell()
        self._cameras = devices.cameras
        probe = make_workflow(name, self._as_manipulator(), self._cameras)
        self.steps = tuple(s.name.strip() for s in probe.steps())

    def _as_manipulator(self) -> Manipulator:
        d = self._devices
        return Manipulator(self._cell, d.ur, d.mir, d.gripper, dict(d.stations), people=d.people)

    def run(self, context) -> None:
        m = self._as_manipulator()
        m.on_message = lambda text: context.events.add("workflow", f"{self.name}: {text}", "warning")
        workflow = make_workflow(self.name, m, self._cameras)
        steps = workflow.steps()
        run = WorkflowRun(self.name, steps, m.sim_time_s, workflow.abort)
        for index, step in enumerate(steps):
            step.preconditions = [_reporter(context, index, run), *step.preconditions]
        run.run()


def _reporter(context, index: int, run: WorkflowRun):
    def report() -> None:
        try:
            context.step(index)
        except Exception:  # the page's abort: the engine stops after this step and runs the safe abort
            run.request_abort()
        return None
    return report


WORKFLOWS = [lambda devices: _UiWorkflow("name_tags", NameTags.title, devices),
             lambda devices: _UiWorkflow("charging", Charging.title, devices)]
