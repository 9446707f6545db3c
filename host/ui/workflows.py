"""The manipulator's workflows as the operator's interface runs them: a small registry, so the
interface needs nothing of a workflow but this interface (docs/ui.md):

    class Workflow(Protocol):
        name: str                 # "name_tags", "charging": the page's buttons and the REST paths
        title: str                # for people
        steps: tuple[str, ...]    # the steps, in order, as the page lists them
        def run(self, context: WorkflowContext) -> None: ...

run() works through its steps, calling context.step(i) as each begins and context.check_abort()
between moves (it raises WorkflowAborted); it uses context.devices (the cell's drivers, with a lock
per device), raises WorkflowRefused when it cannot start (nothing moved) and anything else on
failure. One workflow runs at a time, on its own thread.

Workflows are found at start-up in floorloop.host.manipulation.workflows, when that module exists
and the cell has the manipulator: its `WORKFLOWS` (an iterable of Workflow objects, or of callables
returning one, given the devices: `mir`, `ur`, `gripper`, `stations`, `cell`, `people` (the MiR's
scanners' people watch, or None) and `cameras` (the arm's wrist and ToF cameras, or None), with the
gripper's and the stations' drivers behind their locks) are registered. A name the page knows but nobody registered answers "not available".
"""
from __future__ import annotations

import importlib
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

from floorloop.host.ui.events import EventLog
from floorloop.host.ui.fleet_ops import CommandError

# The workflows the issue names: the page shows them even before anyone has built them.
KNOWN = {"name_tags": "Name tags", "charging": "Self-charging"}
DISCOVERY_MODULE = "floorloop.host.manipulation.workflows"

log = logging.getLogger(__name__)


class WorkflowAborted(Exception):
    """The operator aborted the workflow."""


class WorkflowRefused(Exception):
    """The workflow cannot start here and now (nothing moved): the reason is the message."""


@dataclass
class WorkflowContext:
    devices: object  # ManipulatorDevices
    events: EventLog
    name: str
    steps: tuple[str, ...]
    abort_event: threading.Event = field(default_factory=threading.Event)
    step_index: int = -1
    message: str = ""

    def report(self, index: int, message: str = "") -> None:
        """Progress without the abort check (for an engine that checks aborts itself)."""
        self.step_index, self.message = index, message
        label = self.steps[index] if 0 <= index < len(self.steps) else str(index)
        self.events.add("workflow", f"{self.name}: step {index + 1}/{len(self.steps)} {label}" + (f" ({message})" if message else ""))

    def step(self, index: int, message: str = "") -> None:
        """Step index (of steps) has begun."""
        self.check_abort()
        self.step_index, self.message = index, message
        label = self.steps[index] if 0 <= index < len(self.steps) else str(index)
        self.events.add("workflow", f"{self.name}: step {index + 1}/{len(self.steps)} {label}" + (f" ({message})" if message else ""))

    def check_abort(self) -> None:
        if self.abort_event.is_set():
            raise WorkflowAborted(f"{self.name} aborted by the operator")

    @property
    def aborted(self) -> bool:
        return self.abort_event.is_set()


class Workflow(Protocol):
    name: str
    title: str
    steps: tuple[str, ...]

    def run(self, context: WorkflowContext) -> None: ...


@dataclass
class _Run:
    workflow: Workflow
    context: WorkflowContext
    thread: threading.Thread
    state: str = "running"  # running, done, failed, refused, aborted
    error: str = ""
    started_s: float = field(default_factory=time.monotonic)
    finished_s: float | None = None


class Locked:
    """A driver whose every call holds its device's lock (a Modbus line carries one request at a time:
    the interface's status reads and a workflow's commands must not interleave)."""

    def __init__(self, driver, lock: threading.Lock):
        self._driver, self._lock = driver, lock

    @property
    def __class__(self):  # isinstance() sees the driver's class (a workflow may ask which station it has)
        return type(self._driver)

    def __getattr__(self, name):
        value = getattr(self._driver, name)
        if not callable(value):
            return value

        def locked(*args, **kwargs):
            with self._lock:
                return value(*args, **kwargs)
        return locked


@dataclass
class WorkflowDevices:
    """What a workflow is given: the interface's drivers, the Modbus ones behind their locks, and the cell."""
    mir: object
    ur: object
    gripper: object
    stations: dict
    cell: object
    devices: object  # the ManipulatorDevices (its locks)
    people: object = None  # its people watch (host/manipulation/people_watch.py), when the cell has one
    cameras: object = None  # its wrist and ToF cameras (host/manipulation/workflows.py ArmCameras), likewise

    @property
    def present(self) -> bool:
        return self.devices.present

    def lock(self, device: str) -> threading.Lock:
        return self.devices.lock(device)

    @classmethod
    def of(cls, devices, cell) -> WorkflowDevices:
        gripper = devices.gripper and Locked(devices.gripper, devices.lock("gripper"))
        stations = {name: Locked(driver, devices.lock(f"station:{name}")) for name, driver in devices.stations.items()}
        return cls(devices.mir, devices.ur, gripper, stations, cell, devices, devices.people, devices.cameras)


class WorkflowRegistry:
    def __init__(self, devices, events: EventLog, cell=None):
        self.devices, self.events, self.cell = devices, events, cell
        self._workflows: dict[str, Workflow] = {}
        self._runs: dict[str, _Run] = {}
        self._lock = threading.Lock()

    def register(self, workflow: Workflow) -> None:
        for attribute in ("name", "title", "steps", "run"):
            if not hasattr(workflow, attribute):
                raise TypeError(f"a workflow has {attribute}; {workflow!r} has not")
        self._workflows[workflow.name] = workflow

    def discover(self, module: str = DISCOVERY_MODULE) -> list[str]:
        """Registers the WORKFLOWS of module, if it exists and the cell has the manipulator; returns the
        names registered. A module or workflow that fails to load is said in the event log, not raised
        (the interface runs on without it)."""
        if not getattr(self.devices, "present", False):
            return []
        try:
            found = importlib.import_module(module)
        except ModuleNotFoundError as error:
            if error.name is not None and module.startswith(error.name):
                return []  # the module is not built yet
            self.events.add("workflow", f"workflows: {module} does not load ({error})", "warning")
            return []
        except Exception as error:
            self.events.add("workflow", f"workflows: {module} does not load ({error})", "warning")
            return []
        view = WorkflowDevices.of(self.devices, self.cell)
        names = []
        for entry in getattr(found, "WORKFLOWS", ()):
            try:
                workflow = entry if hasattr(entry, "run") else entry(view)
                self.register(workflow)
            except Exception as error:
                self.events.add("workflow", f"workflows: one of {module}.WORKFLOWS cannot be set up ({error})", "warning")
                continue
            names.append(workflow.name)
        return names

    def _running(self) -> _Run | None:
        return next((r for r in self._runs.values() if r.state == "running"), None)

    def start(self, name: str) -> str:
        if name not in self._workflows:
            if name in KNOWN:
                raise CommandError(501, f"workflow {name!r} is not available in this build (no workflow registered)")
            raise CommandError(404, f"no workflow {name!r} (known: {', '.join(sorted(set(KNOWN) | set(self._workflows)))})")
        if not getattr(self.devices, "present", False):
            raise CommandError(503, "this cell has no manipulator")
        with self._lock:
            running = self._running()
            if running is not None:
                raise CommandError(409, f"workflow {running.workflow.name} is running: abort it first")
            workflow = self._workflows[name]
            context = WorkflowContext(self.devices, self.events, name, tuple(workflow.steps))
            thread = threading.Thread(target=self._work, args=(name,), name=f"ui-workflow-{name}", daemon=True)
            self._runs[name] = _Run(workflow, context, thread)
            self.events.add("workflow", f"{name}: started")  # before its thread can log its end
            thread.start()
        return f"workflow {name} started"

    def _work(self, name: str) -> None:
        run = self._runs[name]
        try:
            run.workflow.run(run.context)
            run.state = "done"
        except Exception as error:
            # The engine's own WorkflowAborted and WorkflowRefused (host/manipulation/workflow.py) count
            # as these by name: this module does not import the engine.
            kind = type(error).__name__
            if isinstance(error, WorkflowAborted) or kind == "WorkflowAborted":
                run.state, run.error = "aborted", str(error)
            elif isinstance(error, WorkflowRefused) or kind == "WorkflowRefused":
                run.state, run.error = "refused", str(error)
            else:  # a workflow's failure is the operator's news, not the server's end
                log.exception("workflow %s failed", name)
                run.state, run.error = "failed", f"{kind}: {error}"
        run.finished_s = time.monotonic()
        self.events.add("workflow", f"{name}: {run.state}" + (f" ({run.error})" if run.error else ""),
                        "info" if run.state == "done" else "warning")

    def abort(self, name: str) -> str:
        run = self._runs.get(name)
        if run is None or run.state != "running":
            if name not in self._workflows and name not in KNOWN:
                raise CommandError(404, f"no workflow {name!r}")
            raise CommandError(409, f"workflow {name!r} is not running")
        run.context.abort_event.set()
        self.events.add("workflow", f"{name}: abort requested", "warning")
        return f"workflow {name}: abort requested"

    def state(self) -> list[dict]:
        names = list(KNOWN) + [n for n in self._workflows if n not in KNOWN]
        rows = []
        for name in names:
            workflow = self._workflows.get(name)
            run = self._runs.get(name)
            rows.append({"name": name, "title": workflow.title if workflow else KNOWN.get(name, name),
                         "available": workflow is not None, "steps": list(workflow.steps) if workflow else [],
                         "state": run.state if run else "idle", "step": run.context.step_index if run else -1,
                         "message": (run.error or run.context.message) if run else ""})
        return rows
