"""`floorloop cell name-tags --sheets N --sim`: name-tag sheets printed and cut, measured the reference's
way on the emulator's truth of each sheet (where the printed corner rectangles and the cut holes are,
from the sheet's top-left and top-right corners: what a ruler would measure), cycle times from the
cell's clock; the reference's Table 1 beside ours. --faults then runs one sheet per fault on a fresh
emulator (vacuum lost mid-transfer, the lid stuck, a printer fault, a cutter fault, a protective stop
mid-move, a blocked path, a person standing on the way, a person in the working area): each must take
effect (a step failed or retried; the blocked drive took longer than the unblocked run's; the arm
waited for the person), then recover or abort safely, with every sheet and the vacuum module accounted
for in the emulator's truth and no contact with a person. Without --sim: the sheets on a real cell's
devices, with the cycle times and the host's account of every sheet (the placement errors are then a
ruler's job)."""
from __future__ import annotations

import contextlib
import math
import re
import threading
from pathlib import Path

import numpy as np
import zenoh

from floorloop.host.geometry import wrap_angle
from floorloop.host.manipulation.cell_frames import arm_base_to_world, working_pose
from floorloop.host.manipulation.detection import DepthCamera
from floorloop.host.manipulation.localise import WristCamera
from floorloop.host.manipulation.name_tags import NameTags
from floorloop.host.manipulation.workflows import ArmCameras, make_workflow
from floorloop.tools.cell_charging import human_contact_row, write_meta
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

PRINTER_STEPS = ("take the vacuum module", "pick a blank from the rack", "lay it on the screen, push it in",
                 "put the vacuum module back", "take the vacuum module ", "pick the sheet off the screen",
                 "lay it in the rack", "put the vacuum module back ")
CUTTER_STEPS = ("remove the surplus", "take the vacuum module  ", "pick the printed sheet from the rack",
                "lay it in the cutter, push it in", "put the vacuum module back  ")
BAR_MM, BAR_DEG, BAR_CYCLE_S = 0.5, 0.1, 60.0
MID_MOVE_S = 1.0  # the protective stop this long into its step: the arm is moving then
FAULTS = ("vacuum_lost", "lid_stuck", "printer_fault", "cutter_fault", "protective_stop", "blocked_path",
          "human_on_the_way", "human_in_working_area")
PERSON_BESIDE_M = 0.8  # inside the arm's 1 m stop distance, clear of the base's body
PERSON_STAYS_S = 8.0


def marks_error(measured, nominal) -> tuple[float, float, float]:
    """Max |x| and |y| error (m) of four marks, and the pattern's rotation (rad) from its top edge."""
    measured, nominal = np.asarray(measured, float), np.asarray(nominal, float)
    error = np.abs(measured - nominal)
    top = measured[1] - measured[0]
    nominal_top = nominal[1] - nominal[0]
    rotation = wrap_angle(math.atan2(top[1], top[0]) - math.atan2(nominal_top[1], nominal_top[0]))
    return float(error[:, 0].max()), float(error[:, 1].max()), abs(rotation)


def edit_tags(tags: int | None):
    if tags is None:
        return None
    return lambda text: re.sub(r"tags = \d+", f"tags = {tags}", text, count=1)


def name_tags(m, camera, depth, sheets: int, injections: dict | None = None) -> NameTags:
    return make_workflow("name_tags", m, ArmCameras(camera, depth), sheets=sheets, faults=injections or {})


def one_run(args, recorder, sheets: int, fault: str | None = None) -> dict:
    with emulated_manipulator(Path(args.cell), edit_tags(args.tags)) as sim:
        cell = sim.cell
        m = connect_manipulator(cell, sim.endpoints)
        camera, depth = WristCamera(sim.session, cell.name), DepthCamera(sim.session, cell.name)
        try:
            prepared(m)
            watch_people(m, sim.session)
            workflow = name_tags(m, camera, depth, sheets, fault_injections(sim, cell, fault) if fault else None)
            with FloorTrace(sim) as trace:
                run = run_workflow("name_tags", workflow, m, recorder, "  ")
            truth = sim.truth()
            if run.state != "done":  # what the cell saw, for the reader of a failed run
                print(f"    the arm's last events: {[e['text'] for e in truth['ur']['events'][-4:]]}; "
                      f"workpiece stops: {truth['workpieces']['stops']}; vacuum: {truth['vacuum']}")
            return {"run": run, "truth": truth, "cell": cell, "host": workflow.accounting(), "fault": fault,
                    "trace": trace, "reach_waits": m.reach_waits}
        finally:
            camera.close()
            depth.close()
            m.close()


def fault_injections(sim, cell, fault: str) -> dict:
    """The scenario's fault, injected once before a step of sheet 1 (group/step -> callable)."""
    def inject(payload):
        return lambda: sim.inject(payload)

    def during(delay_s, payload):  # once the step's first move is under way
        return lambda: threading.Timer(delay_s, sim.inject, [payload]).start()
    blocked = blockage_on_the_way(cell)
    halfway = [(blocked["x_min_m"] + blocked["x_max_m"]) / 2, (blocked["y_min_m"] + blocked["y_max_m"]) / 2]

    def person_for(seconds, where):  # a person who stands there, then walks off
        def leave():
            with contextlib.suppress(RuntimeError, zenoh.ZError):  # the run may be over, its emulator gone
                sim.remove_person("worker")

        def place():
            sim.place_person({"name": "worker", "waypoints": [where]})
            leaving = threading.Timer(seconds, leave)
            leaving.daemon = True
            leaving.start()
        return place
    return {
        "vacuum_lost": {"sheet 1/lay it in the rack": inject({"kind": "vacuum_lost"})},
        "lid_stuck": {"sheet 1/open the lid": inject({"kind": "lid_stuck", "stuck": True})},
        "printer_fault": {"sheet 1/print": lambda: (sim.inject({"kind": "station_fault", "station": "printer",
                                                                "name": "paper_jam"}))},
        "protective_stop": {"sheet 1/pick a blank from the rack": during(MID_MOVE_S, {"kind": "ur_protective_stop",
                                                                                     "reason": "collision"})},
        "cutter_fault": {"sheet 1/cut": inject({"kind": "station_fault", "station": "laser_cutter", "name": "overheat"})},
        "blocked_path": {"sheet 1/drive to the cutter": inject(blocked)},
        "human_on_the_way": {"sheet 1/drive to the cutter": person_for(120.0, halfway)},
        "human_in_working_area": {"sheet 1/take the vacuum module": person_for(PERSON_STAYS_S, beside_the_arm(cell))},
    }[fault]


def beside_the_arm(cell) -> list[float]:
    """A spot PERSON_BESIDE_M from the arm's base, square to the base, parked at the printer (its working area)."""
    pose = working_pose(cell, "printer")
    arm = arm_base_to_world(cell, pose)[:2, 3]
    return [float(arm[0] + PERSON_BESIDE_M * math.sin(pose[2])), float(arm[1] - PERSON_BESIDE_M * math.cos(pose[2]))]


def blockage_on_the_way(cell, size_m: float = 0.6) -> dict:
    """A box on the floor halfway between the printer's and the cutter's working poses, on the way the base
    takes without it (open floor between them), so that it must go round: the fault run's drive is
    checked against the unblocked run's."""
    a, b = working_pose(cell, "printer"), working_pose(cell, "laser_cutter")
    x, y, half = (a[0] + b[0]) / 2, (a[1] + b[1]) / 2, size_m / 2
    return {"kind": "mir_block_path", "x_min_m": x - half, "y_min_m": y - half, "x_max_m": x + half, "y_max_m": y + half}


def took_effect(fault: str, result: dict, unblocked) -> tuple[bool, str]:
    """Whether the injected fault changed what the cell did (else the trial tested nothing): the blocked
    path and the person on the way made the drive to the cutter longer than the unblocked run's; the
    person in the working area made the arm wait; every other fault made a step fail or retry."""
    run = result["run"]
    if fault == "human_in_working_area":
        return result["reach_waits"] > 0, f"the arm waited {result['reach_waits']} time(s) for the person to leave"
    if fault in ("blocked_path", "human_on_the_way"):
        drive = {r.step: r.sim_duration_s for r in run.steps_done if r.status == "ok"}
        clear = {r.step: r.sim_duration_s for r in unblocked.steps_done if r.status == "ok"}
        step = "drive to the cutter"
        if step not in drive or step not in clear:
            return False, f"no {step!r} in both runs"
        return drive[step] > clear[step] + 0.5, f"drive to the cutter {drive[step]:.1f} s (unblocked {clear[step]:.1f} s)"
    hit = [f"{r.step.strip()} {r.status} after {r.attempts}" for r in run.steps_done if r.status != "ok" or r.attempts > 1]
    return bool(hit), "; ".join(hit[:3]) or "every step ok at the first attempt"


def sheet_figures(truth: dict, cell) -> list[dict]:
    spec = cell.workpieces.sheet
    nominal_cut = [(spec.length_m - hx, hy) for hx, hy in spec.cut_holes_m]
    rows = []
    for sheet in truth["workpieces"]["sheets"]:
        if sheet["print_marks_m"] is None:
            continue
        row = {"id": sheet["id"], "state": sheet["state"], "support": sheet["support"], "tags": sheet["tags"],
               "events": sheet["events"],
               "print": marks_error(sheet["print_marks_m"], spec.print_marks_m)}
        if sheet["cut_holes_m"] is not None:
            row["cut"] = marks_error(sheet["cut_holes_m"], nominal_cut)
        rows.append(row)
    return rows


def cycle_times(run) -> tuple[list[float], list[float]]:
    printer, cutter = {}, {}
    for r in run.steps_done:
        if r.status != "ok":
            continue
        if r.step in PRINTER_STEPS:
            printer[r.group] = printer.get(r.group, 0.0) + r.sim_duration_s
        if r.step in CUTTER_STEPS:
            cutter[r.group] = cutter.get(r.group, 0.0) + r.sim_duration_s
    return list(printer.values()), list(cutter.values())


def run_on_devices(args, recorder) -> bool:
    """The sheets on a real cell's devices: each step's check on them, the cycle times on the arm's clock,
    and where the host knows each sheet and the vacuum module to be at the end."""
    with cell_manipulator(Path(args.cell), args.secrets, args.zenoh) as (m, session):
        write_meta(recorder, m.cell, "name-tags", {"sheets": args.sheets, "devices": "real"})
        camera, depth = WristCamera(session, m.cell.name), DepthCamera(session, m.cell.name)
        try:
            prepared(m)
            watch_people(m, session)
            workflow = name_tags(m, camera, depth, args.sheets)
            run = run_workflow("name_tags", workflow, m, recorder, "  ")
        finally:
            camera.close()
            depth.close()
    printer_s, cutter_s = cycle_times(run)
    print("\nsteps (the arm's clock):")
    print(step_table([run]))
    print(f"\nworkflow {run.state}; printer insert + remove max {max(printer_s, default=float('nan')):.0f} s, "
          f"cutter surplus + insert max {max(cutter_s, default=float('nan')):.0f} s; the host's account: "
          f"{workflow.accounting()}")
    recorder.record("event", text=f"name tags: {run.state}", detail=workflow.accounting())
    return run.state == "done"


def run(args, out: Path, recorder) -> bool:
    if not args.sim:
        return run_on_devices(args, recorder)
    from floorloop.cells.description import load_cell
    cell = load_cell(args.cell)
    write_meta(recorder, cell, "name-tags", {"sheets": args.sheets, "tags": args.tags or cell.workpieces.sheet.tags})
    print(f"{args.sheets} sheet(s), {args.tags or cell.workpieces.sheet.tags} tags each:")
    main = one_run(args, recorder, args.sheets)
    figures = sheet_figures(main["truth"], main["cell"])
    done = [f for f in figures if "cut" in f and f["tags"] > 0]
    printer_s, cutter_s = cycle_times(main["run"])
    print("\nsteps (sim time):")
    print(step_table([main["run"]]))
    print("\nper sheet (emulator's truth): print marks max |x|, |y| mm, rotation deg; cut holes the same")
    for f in figures:
        p, c = f["print"], f.get("cut")
        print(f"  {f['id']:9s} {f['state']:8s} tags {f['tags']:3d}  print {p[0] * 1000:.3f} {p[1] * 1000:.3f} "
              f"{math.degrees(p[2]):.4f}" + (f"  cut {c[0] * 1000:.3f} {c[1] * 1000:.3f} {math.degrees(c[2]):.4f}" if c else ""))
        print("            " + "; ".join(f["events"]))
    worst = lambda key, i: max((f[key][i] for f in figures if key in f), default=float("nan"))  # noqa: E731
    print("\n| figure | reference | bar | ours |")
    print("|---|---|---|---|")
    print(f"| sheets printed and cut, fully automatic | 10 | 10 of 10 | {len(done)} of {args.sheets} |")
    print(f"| printer: insert + remove a sheet | 1 min 09 s | <= 60 s | "
          f"{max(printer_s, default=float('nan')):.0f} s (max) |")
    print(f"| cutter: remove surplus + insert a sheet | 1 min 39 s | <= 60 s | "
          f"{max(cutter_s, default=float('nan')):.0f} s (max) |")
    print(f"| print placement error, max | 1 mm (Y), 0.3 deg | <= 0.5 mm, 0.1 deg | {worst('print', 0) * 1000:.2f} mm X, "
          f"{worst('print', 1) * 1000:.2f} mm Y, {math.degrees(worst('print', 2)):.3f} deg |")
    print(f"| cut placement error, max | 1.5 mm (Y), 0.5 mm (X), 0.3 deg | <= 0.5 mm, 0.1 deg | "
          f"{worst('cut', 0) * 1000:.2f} mm X, {worst('cut', 1) * 1000:.2f} mm Y, {math.degrees(worst('cut', 2)):.3f} deg |")
    detections = [r for r in main["run"].steps_done if r.step.startswith("detect the")]
    print(f"| detection of printer, cutter (ToF cloud, issue 15's detector) | 100 % | 100 % | "
          f"{sum(r.status == 'ok' and r.attempts == 1 for r in detections)} of {len(detections)} at the first look |")
    contacts = human_contact_row(main["trace"], main["truth"])
    for f in figures:
        recorder.record("event", text=f"name tags {f['id']}", detail={k: v for k, v in f.items()})
    ok = (len(done) == args.sheets and all(max(f["print"][:2]) <= BAR_MM / 1000 and max(f["cut"][:2]) <= BAR_MM / 1000
                                           and math.degrees(max(f["print"][2], f["cut"][2])) <= BAR_DEG for f in done)
          and not contacts)
    if getattr(args, "faults", False):
        ok &= faults(args, recorder, main["run"])
    plot(main, figures, out)
    main["trace"].plot(cell, out / "name_tags_base_path.png", "name tags")
    return ok


def faults(args, recorder, unblocked, names=FAULTS) -> bool:
    print("\nfaults, one sheet each on a fresh emulator:")
    ok = True
    for fault in names:
        result = one_run(args, recorder, 1, fault)
        run, truth = result["run"], result["truth"]
        sheets = {s["id"]: s["support"] for s in truth["workpieces"]["sheets"]}
        module = truth["workpieces"]["module"]["state"]
        contacts = truth["floor"]["contacts"]
        safe = (truth["ur"]["safety_mode"] == "NORMAL" and module == "fixture" and "module" not in sheets.values()
                and not contacts)
        effect, how = took_effect(fault, result, unblocked)
        gap = result["trace"].closest_m.get("worker")
        print(f"  {fault:21s} workflow {run.state:7s}; module {module}; sheets not in the rack: "
              f"{ {k: v for k, v in sheets.items() if v != 'mir'} }; arm {truth['ur']['safety_mode']}; "
              + (f"closest to the person {gap:.2f} m, contacts {len(contacts)}; " if gap is not None else "")
              + f"{'safe' if safe else 'NOT SAFE'}; the fault {'took effect' if effect else 'DID NOT TAKE EFFECT'}: {how}")
        recorder.record("event", text=f"fault {fault}: {run.state}", detail={"sheets": sheets, "module": module,
                                                                            "host": result["host"], "safe": safe,
                                                                            "took_effect": effect, "effect": how})
        ok &= safe and effect
    return ok


def plot(main: dict, figures: list[dict], out: Path) -> None:
    """A Gantt chart of the steps per sheet and the placement errors (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = main["run"]
    fig, ax = plt.subplots(figsize=(12, 6))
    names = list(dict.fromkeys(r.step.strip() for r in run.steps_done))
    t0 = min(r.sim_start_s for r in run.steps_done)
    for r in run.steps_done:
        y = names.index(r.step.strip())
        colour = {"ok": "tab:green", "failed": "tab:red"}.get(r.status, "tab:grey")
        ax.barh(y, r.sim_duration_s, left=r.sim_start_s - t0, color=colour, edgecolor="black", linewidth=0.3)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("sim time (s)")
    ax.set_title("name tags: steps per sheet")
    fig.tight_layout()
    fig.savefig(out / "name_tags_gantt.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, marker in (("print", "o"), ("cut", "s")):
        xs = [f[key][0] * 1000 for f in figures if key in f]
        ys = [f[key][1] * 1000 for f in figures if key in f]
        ax.scatter(xs, ys, marker=marker, label=key)
    ax.axhline(BAR_MM, color="red", linestyle="--", linewidth=0.8)
    ax.axvline(BAR_MM, color="red", linestyle="--", linewidth=0.8, label="bar 0.5 mm")
    ax.set_xlabel("max |x| error (mm)")
    ax.set_ylabel("max |y| error (mm)")
    ax.legend()
    ax.set_title("placement errors per sheet (emulator's truth)")
    fig.tight_layout()
    fig.savefig(out / "name_tags_errors.png", dpi=110)
    plt.close(fig)
