"""The registry of the manipulator's workflows: name -> start / abort / progress, for the operator's
interface (host/ui/workflows.py discovers `WORKFLOWS` here) and any other caller (docs/architecture.md).

    registry = WorkflowRegistry(manipulator, localise=...)   # a host.manipulation.devices.Manipulator
    registry.names()                        # ["name_tags", "charging"]
    registry.start("charging", trials=...)  # on its own thread; one workflow at a time
    registry.progress("charging")           # {"state", "step", "index", "total", "steps": [...], "error"}
    registry.abort("charging")              # stops after the move under way, then the safe abort

For the operator interface each entry of WORKFLOWS is a callable given its devices (mir, ur, gripper,
stations, and the cell when it has one) that returns an object with name, title, steps and
run(context): run() drives the engine and reports each step to context.step(i) as it starts, and
between steps context.check_abort() (raises to abort: the safe abort then runs).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

from floorloop.cells.description import load_cell
from floorloop.host.manipulation.charging import Charging, ChargingOptions
from floorloop.host.manipulation.devices import Manipulator
from floorloop.host.manipulation.name_tags import NameTagOptions, NameTags
from floorloop.host.manipulation.workflow import Progress, WorkflowError, WorkflowRun

FACTORIES = {
    "name_tags": lambda m, localise, **options: NameTags(m, NameTagOptions(**options), localise),
    "charging": lambda m, localise, **options: Charging(m, ChargingOptions(**options), localise),
}


@dataclass
class _Entry:
    run: WorkflowRun
    thread: threading.Thread
    last: Progress | None = None
    error: str = ""


@dataclass
class WorkflowRegistry:
    manipulator: Manipulator
    localise: object = None  # station -> frame (host/manipulation/localise.py); None: the MiR's localisation
    recorder: object = None
    _runs: dict[str, _Entry] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def names(self) -> list[str]:
        return list(FACTORIES)

    def start(self, name: str, **options) -> WorkflowRun:
        if name not in FACTORIES:
            raise KeyError(f"no workflow {name!r} (known: {', '.join(FACTORIES)})")
        with self._lock:
            if any(e.thread.is_alive() for e in self._runs.values()):
                raise RuntimeError("a workflow is running: abort it first")
            workflow = FACTORIES[name](self.manipulator, self.localise, **options)
            entry = _Entry(None, None)
            run = WorkflowRun(name, workflow.steps(), self.manipulator.sim_time_s, workflow.abort, self.recorder,
                              lambda p: setattr(entry, "last", p))
            entry.run = run
            entry.thread = threading.Thread(target=self._work, args=(entry,), name=f"workflow-{name}", daemon=True)
            self._runs[name] = entry
            entry.thread.start()
            return run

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
        probe = FACTORIES[name](self._as_manipulator(), None)
        self.steps = tuple(s.name.strip() for s in probe.steps())

    def _as_manipulator(self) -> Manipulator:
        d = self._devices
        return Manipulator(self._cell, d.ur, d.mir, d.gripper, dict(d.stations), people=getattr(d, "people", None))

    def run(self, context) -> None:
        m = self._as_manipulator()
        m.on_message = lambda text: context.events.add("workflow", f"{self.name}: {text}", "warning")
        workflow = FACTORIES[self.name](m, None)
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
