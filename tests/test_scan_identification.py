"""Machine identification from the emulated MiR's safety scanners (sim_bridge/sensors/scan_dataset.py)
by point counts, by ICP and by global registration (FPFH + RANSAC + ICP) (host/vision/scan_identification.py),
on a held-out set: the methods' settings were chosen on seed 1; these scans are seed 2. The truth is the
layout the emulator scanned.

FLOORLOOP_SCAN_TRIALS sets the number of scans (make scenarios: 1000; here 150); the global registration,
some 30 times slower than ICP, runs on the first FLOORLOOP_SCAN_GLOBAL_TRIALS of them (make scenarios:
1000; here 30)."""
import math
import os
from dataclasses import replace

import numpy as np
import pytest
from laser_figures import figures_dir, identification_figure

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.host.vision.scan_identification import (
    GlobalRegistration,
    Icp,
    PointCounts,
    candidates_from_cell,
    expected_place,
    scan_points_world,
)
from floorloop.protocol.laser_scans import LaserScan, decode_scan
from floorloop.sim_bridge.sensors.scan_dataset import CATALOGUE, generate

TRIALS = int(os.environ.get("FLOORLOOP_SCAN_TRIALS", "150"))
GLOBAL_TRIALS = min(TRIALS, int(os.environ.get("FLOORLOOP_SCAN_GLOBAL_TRIALS", "30")))
HELD_OUT_SEED = 2
MODELS = {m.name: m for m in CATALOGUE}


def identify_all(method, scans, layouts):
    correct, seconds = 0, []
    for messages, layout in zip(scans, layouts):
        points, eye = scan_points_world([decode_scan(m) for m in messages])
        target = next(m for m in layout["machines"] if m["name"] == layout["target"])
        answer = method.identify(points, tuple(target["expected"]), [MODELS[m["model"]] for m in layout["machines"]],
                                 tuple(eye))
        correct += answer.model == layout["target_model"]
        seconds.append(answer.seconds)
    return correct / len(layouts), float(np.mean(seconds))


def test_point_counts_identify_the_machine_on_held_out_scans(tmp_path):
    scans, layouts = generate(HELD_OUT_SEED, TRIALS)
    assert {len(m["machines"]) for m in layouts} <= {3, 4, 5, 6} and all(m["clutter"] for m in layouts)
    results = {method.name: (TRIALS, *identify_all(method, scans, layouts)) for method in (PointCounts(), Icp())}
    # The global registration on the first GLOBAL_TRIALS, and ICP on the same ones for its ratio.
    subset = (scans[:GLOBAL_TRIALS], layouts[:GLOBAL_TRIALS])
    global_registration = GlobalRegistration()
    results[global_registration.name] = (GLOBAL_TRIALS, *identify_all(global_registration, *subset))
    icp_subset = identify_all(Icp(), *subset)
    print(f"\nmachine identification, held-out scans (seed {HELD_OUT_SEED}), 3-6 machines, people and a base:")
    print(f"{'method':<18}{'scans':>7}{'accuracy':>10}{'CPU ms/scan':>14}")
    for name, (count, accuracy, seconds) in results.items():
        print(f"{name:<18}{count:>7}{accuracy:>10.1%}{seconds * 1e3:>14.3f}")
    (_, *counts), (_, *icp), (_, *fpfh) = results["point counts"], results["ICP"], results[global_registration.name]
    print(f"point counts {icp[1] / counts[1]:.0f}x faster than ICP per scan; the global registration "
          f"{fpfh[1] / icp_subset[1]:.0f}x slower than ICP on its {GLOBAL_TRIALS} scans (ICP there: {icp_subset[0]:.1%})")
    assert counts[0] >= 0.99
    assert icp[0] >= 0.95  # the baseline works: it is a fair comparison
    # From no initial pose, on one or two seen sides of a box, it finds the machine most of the time only
    # (the figure is printed): it must at least beat guessing among the 3-6 candidates by far.
    assert fpfh[0] >= 0.5
    # The picture: the first scan, its boxes and the answer.
    points, _ = scan_points_world([decode_scan(m) for m in scans[0]])
    target = next(m for m in layouts[0]["machines"] if m["name"] == layouts[0]["target"])
    answer = PointCounts().identify(points, tuple(target["expected"]), [MODELS[m["model"]] for m in layouts[0]["machines"]])
    path = identification_figure(figures_dir(tmp_path) / "scan_identification.png", points, layouts[0], MODELS,
                                 answer.model, PointCounts().margin_m)
    print(f"picture: {path}")


def test_a_scan_with_no_valid_returns_gives_no_answer_and_says_why():
    empty = LaserScan("front", 1, 0.0, 0.0, -2.35, 0.0087, 0.05, 20.0, (0.39, 0.24, 0.2, 0, 0, 0.785),
                      np.zeros(541, np.uint16), np.zeros(541, np.uint8), (8.0, 1.5, 0.0))
    points, eye = scan_points_world([empty])
    for method in (PointCounts(), Icp(), GlobalRegistration()):
        answer = method.identify(points, (9.0, 1.5, 0.0), list(CATALOGUE), tuple(eye))
        assert answer.model is None and answer.reason == "no valid returns in the scans"
    # Two stray returns amid the place (inside every body): nothing to register, no model fits.
    for method in (Icp(), GlobalRegistration()):
        stray = method.identify(np.array([[9.0, 1.5], [9.05, 1.5]]), (9.0, 1.5, 0.0), list(CATALOGUE), (8.0, 1.5))
        assert stray.model is None and "no candidate model fits" in stray.reason
    far = PointCounts().identify(np.array([[0.0, 0.0]]), (9.0, 1.5, 0.0), list(CATALOGUE))
    assert far.model is None and "near the place" in far.reason
    with pytest.raises(ValueError, match="no base pose"):
        scan_points_world([replace(empty, base_pose=None)])
    with pytest.raises(ValueError, match="no candidate"):
        PointCounts().identify(points, (9.0, 1.5, 0.0), [])


def test_a_machine_model_missing_from_the_cell_is_named(tmp_path):
    cell = load_cell(DEFAULT_CELL)
    with pytest.raises(KeyError, match="no \\[\\[machine_model\\]\\] 'ring station'"):
        candidates_from_cell(cell, ["printer", "ring station"])
    with pytest.raises(KeyError, match="no \\[\\[machine\\]\\] 'press'"):
        expected_place(cell, "press")
    broken = tmp_path / "broken.toml"
    broken.write_text(DEFAULT_CELL.read_text().replace('model = "laser cutter"', 'model = "laser kutter"'))
    with pytest.raises(ValueError, match="laser kutter.*is not a \\[\\[machine_model\\]\\]"):
        load_cell(broken)


def test_the_default_cell_machines_are_identified_from_the_working_positions():
    """The default cell's own stations: the base parked at each working position (its scanners as the
    cell file mounts them) tells the printer from the laser cutter."""
    from floorloop.cells.sensor_specs import floor_matrix
    from floorloop.sim_bridge.sensors.laser_devices import LaserScanners

    cell = load_cell(DEFAULT_CELL)
    scanners = LaserScanners(cell, lambda: None, 3)
    candidates = candidates_from_cell(cell)
    for machine, position in (("printer", "Printer"), ("laser_cutter", "Laser cutter")):
        at = next(p for p in cell.mir.map.positions if p.name == position)
        base = floor_matrix(at.x_m, at.y_m - 0.3 * math.sin(at.heading_rad), at.heading_rad)  # backed off 0.3 m
        base[0, 3] -= 0.3 * math.cos(at.heading_rad)
        scans = [scanners.scan(name, base, 0.0, 1) for name in ("front", "rear")]
        points, eye = scan_points_world(scans)
        place, model = expected_place(cell, machine)
        for method in (PointCounts(), Icp(), GlobalRegistration()):
            answer = method.identify(points, place, candidates, tuple(eye))
            print(f"{machine}: {method.name} says {answer.model} ({answer.scores})")
            assert answer.model == model.name
