"""floorloop experiments: the reference experiments on the emulated cell, final errors from the world's
ground truth.

    floorloop experiments [CELL] [--single N] [--multi N] [--sequential N] [--robustness]
                          [--calibration DIR] [--record FILE] [--plot DIR] [--local-planner NAME]

(1) single: each robot in turn, N trials per robot, each to another target (trials.py chooses them for
    any cell), the others parked where their trials left them.
(2) multi: every robot at once, as many targets as robots (optimal assignment, collision avoidance),
    N trials; and --sequential N trials of the reference's mode (one robot after the other).
No robot starts within 0.3 m of its target, and each must drive that far (ground truth): a trial that
does not is an experiment error, never a success. Targets with a heading are arrived at that heading.
Robustness (--robustness): a parallel trial under 20% packet loss on every link, one with a 1 s
dropout of every camera, one with a robot rebooted mid-run, one with the light at half, one with a
shadow crossing the arena (tools/light_scenarios.py), and a symmetric swap of two robots
nose to nose; each shows that its fault took effect and whether the robots reached their targets.

The bars (issue 13's): final error mean <= 1.0 mm and p95 <= 1.5 mm in every mode, every trial a
success, no collisions, no experiment errors. The exit status is 0 when they hold. The share of one
core perception takes for every camera at its rate is printed beside its bar (<= 25 %), which is a
speed and so is checked by `make bench` (tools/bench_perception.py), not here.
"""
from __future__ import annotations

import argparse
import math
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from floorloop.cells.description import DEFAULT_CELL, CellDescription, load_cell
from floorloop.cells.laser_specs import LOCAL_PLANNERS
from floorloop.host.fleet.controller import FleetController, FleetSettings
from floorloop.host.recording import Recorder, TrialSummary, summarize
from floorloop.tools.bench_perception import BAR_PERCEPTION_CORE_SHARE
from floorloop.tools.cell_session import emulated_cell, fleet_session, measure_intrinsics, robot_drivers
from floorloop.tools.trials import Experiments, Trial

BAR_MEAN_MM = 1.0
BAR_P95_MM = 1.5
# Mean time to target before issue 13 (2 mm stopping tolerance, 0.2 m/s), for comparison: (cell, mode) -> s.
TIME_BEFORE_S = {("default", "single"): 14.5, ("default", "parallel"): 12.5}


def record_meta(recorder: Recorder, cell: CellDescription, mode: str, settings: dict | None = None) -> None:
    """Opens a part of the recording (each experiment is one)."""
    recorder.record("meta", cell=cell.name, mode=mode,
                    arena={"length_m": cell.arena.length_m, "width_m": cell.arena.width_m},
                    targets={str(t.id): [t.x_m, t.y_m] for t in cell.targets},
                    obstacles=[[o.x_min_m, o.y_min_m, o.x_max_m, o.y_max_m] for o in cell.obstacles],
                    robots=sorted(cell.robot_ids),
                    started=datetime.now(timezone.utc).isoformat(), settings=settings or {})


def summaries_of(trials: dict[str, list[Trial]]) -> dict[str, TrialSummary]:
    records = []
    for mode, mode_trials in trials.items():
        records.append({"kind": "meta", "mode": mode})
        records.extend({"kind": "trial", **t.record()} for t in mode_trials)
    return summarize(records)


def meets_bars(summary: TrialSummary) -> bool:
    return (summary.mean_error_m * 1000 <= BAR_MEAN_MM and summary.p95_error_m * 1000 <= BAR_P95_MM
            and summary.success_rate == 1.0 and summary.collisions == 0)


def print_table(cell_name: str, summaries: dict[str, TrialSummary], trials: dict[str, list[Trial]]) -> bool:
    """The result table (with the host's estimate's error standing at the end, the final heading error
    and the time to target before issue 13); whether every mode meets its bars."""
    print(f"\n{'mode':<11}{'trials':>7}{'mean mm':>9}{'p95 mm':>8}{'max mm':>8}{'est mm':>8}{'hdg deg':>8}"
          f"{'success':>9}{'collisions':>11}{'time s':>8}{'before s':>9}  bars mean/p95 mm  verdict")
    passed = True
    for mode, s in summaries.items():
        ok = meets_bars(s)
        passed &= ok
        estimates = [t.estimate_error_m for t in trials[mode] if not math.isnan(t.estimate_error_m)]
        headings = [abs(t.heading_error_rad) for t in trials[mode] if t.heading_error_rad is not None]
        took = f"{s.mean_time_to_target_s:.1f}" if s.mean_time_to_target_s is not None else "--"
        print(f"{mode:<11}{s.trials:>7}{s.mean_error_m * 1000:>9.2f}{s.p95_error_m * 1000:>8.2f}"
              f"{s.max_error_m * 1000:>8.2f}{np.mean(estimates) * 1000 if estimates else math.nan:>8.2f}"
              f"{math.degrees(max(headings)) if headings else math.nan:>8.2f}{s.success_rate * 100:>8.0f}%"
              f"{s.collisions:>11}{took:>8}{TIME_BEFORE_S.get((cell_name, mode), math.nan):>9.1f}"
              f"  {BAR_MEAN_MM:.1f}/{BAR_P95_MM:.1f}          {'pass' if ok else 'FAIL'}")
    print("(final errors against the emulator's ground truth; est: the host's estimate's error against it, standing "
          "at the target; hdg: the largest final heading error of targets with a heading; before: the time to "
          "target before issue 13)")
    return passed


def perception_share(fleet: FleetController) -> tuple[float, str]:
    """The share of one core perception needs for every camera at its rate (from its thread's CPU time per
    frame: on a shared machine, other processes' load does not inflate it)."""
    frames = sum(p.stats.frames for p in fleet.perception.values())
    busy_s = sum(p.stats.busy_s for p in fleet.perception.values())
    rate_hz = sum(c.rate_hz for c in fleet.cell.cameras)
    per_frame_s = busy_s / max(frames, 1)
    share = per_frame_s * rate_hz
    return share, (f"perception: {frames} frames, {per_frame_s * 1000:.2f} ms of CPU a frame with {len(fleet.drivers)} robots:"
                   f" {share:.1%} of one core for {len(fleet.cell.cameras)} cameras at {rate_hz:.0f} frames/s"
                   f" (bar {BAR_PERCEPTION_CORE_SHARE:.0%}, checked by make bench); "
                   + ", ".join(f"{name} {p.stats.as_dict()}" for name, p in sorted(fleet.perception.items())))


def run_experiments(cell_file: Path, single: int, multi: int, sequential: int, robustness: bool,
                    record: Path | None, calibration_dir: Path | None = None,
                    measure_lenses: bool = False, local_planner: str | None = None
                    ) -> tuple[bool, dict[str, TrialSummary], Experiments]:
    """measure_lenses: first measure the cameras' intrinsics into calibration_dir from chessboard
    views (as a lab would), then run on them."""
    with emulated_cell(cell_file) as (sim, cell_copy):
        cell = load_cell(cell_copy)
        if measure_lenses:
            errors = measure_intrinsics(sim, cell, calibration_dir)
            print("camera intrinsics measured from held chessboard views: RMS reprojection "
                  + ", ".join(f"{name} {error:.3f} px" for name, error in errors.items())
                  + f" (written to {calibration_dir})", flush=True)
        recorder = Recorder(record, overwrite=True) if record else None
        modes = [mode for mode, n in (("single", single), ("parallel", multi), ("sequential", sequential)) if n]
        if recorder is not None and modes:  # connecting and calibrating belong to the first experiment's part
            record_meta(recorder, cell, modes[0])

        def part(mode: str, settings: dict) -> None:
            if recorder is not None and mode != modes[0]:
                record_meta(recorder, cell, mode, settings)

        try:
            with fleet_session(cell, sim.session, robot_drivers(cell, sim.endpoints), recorder=recorder,
                               calibration_dir=calibration_dir,
                               settings=FleetSettings(local_planner=local_planner)) as fleet:
                print(f"emulated cell {cell.name} in its own process (zenoh {sim.endpoint}); "
                      f"{len(fleet.drivers)} robots connected, {len(fleet.perception)} cameras calibrated", flush=True)
                experiments = Experiments(fleet, sim, recorder)
                try:
                    if single:
                        print(f"\n(1) single robot, {single} trials per robot, each to another target")
                        part("single", {"trials_per_robot": single})
                        experiments.single(single)
                    if multi:
                        print(f"\n(2) {len(fleet.drivers)} robots at once, {multi} trials")
                        part("parallel", {"trials": multi})
                        experiments.multi(multi)
                    if sequential:
                        print(f"\n(2) sequential dispatch (the reference's mode), {sequential} trials")
                        part("sequential", {"trials": sequential})
                        experiments.multi(sequential, sequential=True)
                    passed = True
                    if robustness:
                        print("\nrobustness")
                        for name, ok, detail in experiments.robustness():
                            print(f"  {name}: {detail}: {'pass' if ok else 'FAIL'}", flush=True)
                            passed &= ok
                    experiments.perception_core_share, text = perception_share(fleet)
                    print(f"\n{text}")
                finally:
                    experiments.close()
                summaries = summaries_of(experiments.trials)
                passed &= print_table(cell.name, summaries, experiments.trials)
                for error in experiments.errors:
                    print(f"EXPERIMENT ERROR: {error}")
                passed &= not experiments.errors
                return passed, summaries, experiments
        finally:
            if recorder is not None:
                recorder.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop experiments", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cell", nargs="?", default=str(DEFAULT_CELL))
    parser.add_argument("--single", type=int, default=30, help="trials per robot of experiment (1)")
    parser.add_argument("--multi", type=int, default=30, help="trials of experiment (2), all robots at once")
    parser.add_argument("--sequential", type=int, default=1, help="trials of experiment (2) in sequential mode")
    parser.add_argument("--robustness", action="store_true", help="run the robustness scenarios too")
    parser.add_argument("--calibration", type=Path, help="camera intrinsics (floorloop calibrate); default: the cell's")
    parser.add_argument("--record", type=Path, help="write the run to this JSON Lines file")
    parser.add_argument("--plot", type=Path, help="draw the recording's plots into this folder (needs --record)")
    parser.add_argument("--local-planner", choices=LOCAL_PLANNERS,
                        help="the fleet's local planner (default: the cell file's [fleet] local_planner)")
    args = parser.parse_args(argv)
    if args.plot and not args.record:
        parser.error("--plot needs --record")
    passed, _, _ = run_experiments(Path(args.cell), args.single, args.multi, args.sequential, args.robustness,
                                   args.record, args.calibration, local_planner=args.local_planner)
    if args.plot:
        from floorloop.tools import plot
        plot.main([str(args.record), "--out", str(args.plot)])
    print("experiments passed" if passed else "experiments FAILED")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
