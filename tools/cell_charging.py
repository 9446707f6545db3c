"""`floorloop cell charge --trials N --sim`: plug-in charging trials with base parking noise (the base
sent to its working pose plus a random offset, which the host does not use: it localises the station
by its chessboard), measured on the emulator's truth (the plug seated in the socket, the station's
delivered charge, the base's true pose), with the reference's figure beside ours; and the refusals
before anything moves (station missing, gripper not activated, working position unreachable).
Without --sim: trials on a real cell's devices, each trial's success as they report it."""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from floorloop.host.geometry import wrap_angle
from floorloop.host.manipulation.cell_frames import working_pose
from floorloop.host.manipulation.charging import Charging, ChargingOptions
from floorloop.host.manipulation.detection import DepthCamera
from floorloop.host.manipulation.localise import WristCamera
from floorloop.host.manipulation.workflow import WorkflowRefused, WorkflowRun
from floorloop.host.manipulation.workflows import ArmCameras, make_workflow
from floorloop.tools.cell_workflows import (
    cell_manipulator,
    connect_manipulator,
    emulated_manipulator,
    prepared,
    run_workflow,
    step_table,
    watch_people,
)
from floorloop.tools.floor_trace import FloorTrace

REFERENCE_PLUG_IN = "92 % of 50"
BAR_SUCCESS = 0.99


def write_meta(recorder, cell, workflow: str, settings: dict) -> None:
    recorder.record("meta", cell=cell.name, mode="single", arena={"length_m": cell.arena.length_m,
                    "width_m": cell.arena.width_m}, targets={}, obstacles=[], robots=[],
                    started=time.strftime("%Y-%m-%dT%H:%M:%S"), settings={"workflow": workflow, **settings})


def parking_noise(rng: np.random.Generator, noise_m: float, noise_rad: float) -> tuple[float, float, float]:
    """Uniform in a disc of noise_m and in +-noise_rad."""
    radius, angle = noise_m * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    return radius * math.cos(angle), radius * math.sin(angle), rng.uniform(-noise_rad, noise_rad)


def run(args, out: Path, recorder) -> bool:
    if not args.sim:
        return run_on_devices(args, recorder)
    rng = np.random.default_rng(args.seed)
    with emulated_manipulator(Path(args.cell)) as sim:
        cell = sim.cell
        write_meta(recorder, cell, "charge", {"trials": args.trials, "noise_m": args.noise_m, "noise_rad": args.noise_rad})
        m = connect_manipulator(cell, sim.endpoints)
        camera, depth = WristCamera(sim.session, cell.name), DepthCamera(sim.session, cell.name)
        try:
            prepared(m)
            watch_people(m, sim.session)
            return trials(args, sim, m, camera, depth, rng, recorder, out)
        finally:
            camera.close()
            depth.close()
            m.close()


def run_on_devices(args, recorder) -> bool:
    """Trials on a real cell: the base parks as it parks (its own error is the noise); a trial succeeds
    when every step's check on the devices passed (the station's contacts closed, the battery rose)."""
    with cell_manipulator(Path(args.cell), args.secrets, args.zenoh) as (m, session):
        write_meta(recorder, m.cell, "charge", {"trials": args.trials, "devices": "real"})
        camera, depth = WristCamera(session, m.cell.name), DepthCamera(session, m.cell.name)
        runs = []
        try:
            prepared(m)
            watch_people(m, session)
            for trial in range(args.trials):
                print(f"trial {trial + 1}:", flush=True)
                runs.append(run_workflow("charging", fresh_trial(m, camera, depth), m, recorder, "  "))
                recorder.record("event", text=f"charge trial {trial + 1}: {runs[-1].state}",
                                detail={"trial": trial + 1, "state": runs[-1].state})
        finally:
            camera.close()
            depth.close()
    done = sum(r.state == "done" for r in runs)
    print("\nsteps (the arm's clock):")
    print(step_table(runs))
    print(f"\nplug-in charging as the devices report it (the station's contacts, the MiR's battery): "
          f"{done} of {len(runs)}")
    return done == len(runs)


def fresh_trial(m, camera, depth, noise=(0.0, 0.0, 0.0)) -> Charging:
    """A trial's workflow, after sending the base off the working position so that each trial parks afresh."""
    park = working_pose(m.cell, "charger")
    m.drive_to(park[0], park[1] - 0.6, park[2])
    return make_workflow("charging", m, ArmCameras(camera, depth), park_offset=noise, charge_s=3.0)


def _refusal_cases(args, sim, m) -> list[tuple[str, str | None, bool]]:
    """(case, refusal text, whether the arm and base stood still), each before anything moved."""
    cell = sim.cell
    cases = []

    def attempt(case: str, workflow: Charging) -> None:
        before = sim.truth()
        run = WorkflowRun("charging", workflow.steps(), m.sim_time_s, workflow.abort)
        text = None
        try:
            run.run()
        except WorkflowRefused as refused:
            text = str(refused)
        after = sim.truth()
        still = (math.dist(before["ur"]["tcp_pose_world"][:3], after["ur"]["tcp_pose_world"][:3]) < 1e-4 and
                 math.dist((before["mir"]["x_m"], before["mir"]["y_m"]), (after["mir"]["x_m"], after["mir"]["y_m"])) < 1e-3)
        cases.append((case, text, still))

    attempt("station missing", Charging(m, ChargingOptions(station="no_such_charger")))
    far = dataclasses.replace(cell.workpieces, plug=dataclasses.replace(cell.workpieces.plug, socket=dataclasses.replace(
        cell.workpieces.plug.socket, y_m=cell.workpieces.plug.socket.y_m + 0.7)))
    attempt("unreachable working position", Charging(dataclasses.replace(m, cell=dataclasses.replace(cell, workpieces=far))))
    m.gripper.deactivate()
    attempt("gripper not activated", Charging(m))
    m.gripper.activate()
    return cases


def _trial(args, sim, m, camera, depth, rng, recorder, trial: int, park, runs: list) -> dict:
    """One charging trial from a fresh park; its figures from the emulator's truth."""
    noise = parking_noise(rng, args.noise_m, args.noise_rad)
    workflow = fresh_trial(m, camera, depth, noise)
    before = sim.truth()
    print(f"trial {trial + 1}: parking noise ({noise[0] * 1000:+.1f}, {noise[1] * 1000:+.1f}) mm, "
          f"{math.degrees(noise[2]):+.2f} deg", flush=True)
    run = run_workflow("charging", workflow, m, recorder, "  ")
    runs.append(run)
    after = sim.truth()
    plug = after["workpieces"]["plug"]
    inserted = plug["insertions"] > before["workpieces"]["plug"]["insertions"]
    charged = after["stations"]["charger"]["delivered_charge_c"] > before["stations"]["charger"]["delivered_charge_c"]
    true_park = (after["mir"]["x_m"], after["mir"]["y_m"], after["mir"]["heading_rad"])
    park_error_m = math.dist(true_park[:2], park[:2])
    park_error_rad = abs(wrap_angle(true_park[2] - park[2]))
    detected = any(r.step == "detect the charger" and r.status == "ok" for r in run.steps_done)
    success = inserted and charged and run.state == "done"
    result = {"trial": trial + 1, "success": success, "inserted": inserted, "charged": charged, "detected": detected,
              "park_error_m": park_error_m, "park_error_rad": park_error_rad,
              "contact_error": plug["contact_error"], "jams": plug["jams"] - before["workpieces"]["plug"]["jams"],
              "cycle_s": sum(r.sim_duration_s for r in run.steps_done)}
    recorder.record("event", text=f"charge trial {trial + 1}: {'ok' if success else 'failed'}", detail=result)
    return result


def trials(args, sim, m, camera, depth, rng, recorder, out: Path) -> bool:
    """The refusals, then args.trials trials on a running emulator (sim) with its drivers (m), prepared."""
    cell = sim.cell
    print("refusals before anything moves:")
    refused = _refusal_cases(args, sim, m)
    for case, text, still in refused:
        print(f"  {case:30s} {'refused' if text else 'NOT REFUSED'}, {'nothing moved' if still else 'MOVED'}: {text}")
    park = working_pose(cell, "charger")
    results, runs = [], []
    with FloorTrace(sim) as trace:
        for trial in range(args.trials):
            results.append(_trial(args, sim, m, camera, depth, rng, recorder, trial, park, runs))
    trace.plot(cell, out / "charging_base_path.png", "plug-in charging")
    ok = sum(r["success"] for r in results)
    print("\nsteps (sim time):")
    print(step_table(runs))
    lateral = [r["contact_error"]["lateral_m"] * 1000 for r in results if r["contact_error"]]
    print("\n| figure | reference | bar | ours |")
    print("|---|---|---|---|")
    print(f"| plug-in charging success | {REFERENCE_PLUG_IN} | >= 99 % of 100, parking noise <= 30 mm, 2 deg | "
          f"{ok} of {len(results)} ({100 * ok / max(len(results), 1):.0f} %) |")
    print(f"| base parking error (truth), max | - | - | {max(r['park_error_m'] for r in results) * 1000:.1f} mm, "
          f"{math.degrees(max(r['park_error_rad'] for r in results)):.2f} deg |")
    if lateral:
        print(f"| plug's lateral error at the socket's mouth, max | - | capture {cell.workpieces.plug.capture_lateral_m * 1000:.1f} mm "
              f"| {max(lateral):.2f} mm |")
    print(f"| cycle (park, localise, plug in, charge, unplug), mean | - | - | {np.mean([r['cycle_s'] for r in results]):.0f} s |")
    print(f"| detection of the charging station (ToF cloud, issue 15's detector) | 100 % | 100 % | "
          f"{sum(r['detected'] for r in results)} of {len(results)} |")
    print(f"| refusals before anything moves | - | all | {sum(bool(t) and s for _, t, s in refused)} of {len(refused)} |")
    contacts = human_contact_row(trace, sim.truth())
    return ok >= math.ceil(BAR_SUCCESS * len(results)) and all(t and s for _, t, s in refused) and not contacts


def human_contact_row(trace: FloorTrace, truth: dict) -> dict:
    """Prints the table's human-contact row (the truth: contacts, the closest gap to each person); the contacts."""
    contacts = {k: v for k, v in truth["floor"]["contacts"].items() if k.startswith("mir|human/")}
    closest = ", ".join(f"{name} {gap:.2f} m" for name, gap in sorted(trace.closest_m.items())) or "no person on the floor"
    print(f"| human contact | not reported | 0 contacts; minimum human distance printed | {len(contacts)} contacts; "
          f"closest: {closest} |")
    return contacts
