"""Issue 15's close-range part: the socket's slot holes and the plug's pins from several ToF views taken
by moving the arm (host/vision/clouds/socket_fusion.py), on seeded held-out sets from the emulator's
renderer (sim_bridge/sensors/connector_dataset.py), measured against the scene's geometry.

FLOORLOOP_CONNECTOR_SETS sets the held-out set's size (make scenarios: 300; here 20)."""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest

from floorloop.cells.checks import Invalid
from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.cells.workpiece_specs import ConnectorSpec, _check_connector
from floorloop.host.vision.clouds import socket_fusion as sf
from floorloop.sim_bridge.sensors import connector_scene
from floorloop.sim_bridge.sensors.connector_dataset import ConnectorSets, _look_at
from floorloop.sim_bridge.sensors.scene import Scene
from floorloop.sim_bridge.sensors.tof_camera import TofRenderer

HELD_OUT_SEED = 20261217  # nothing was chosen on it (the thresholds were set on seed 1)
SETS = int(os.environ.get("FLOORLOOP_CONNECTOR_SETS", "20"))
BAR_MM = 1.0


@pytest.fixture(scope="module")
def cell():
    return load_cell(DEFAULT_CELL)


def test_connector_geometry_comes_from_the_cell_file_and_is_checked(cell):
    c = cell.workpieces.plug.connector
    assert (c.pins, c.pitch_m, c.slot_width_m, c.slot_depth_m) == (3, 0.016, 0.008, 0.02)
    for bad in (dict(pin_width_m=0.009), dict(slot_width_m=0.02), dict(pins=0), dict(pin_length_m=0.03),
                dict(body_m=(0.05, 0.03))):
        with pytest.raises(Invalid):
            _check_connector(dataclasses.replace(c, **bad))
    _check_connector(ConnectorSpec())


def test_the_tof_sees_slots_as_recesses_and_other_renders_are_unchanged(cell):
    plain = Scene(dataclasses.replace(cell, workpieces=None))
    scene = Scene(cell)
    tof = TofRenderer(cell.tof_camera, 0)
    body = connector_scene.charger_bodies(cell)[0]
    top = scene.station_frames[body.station]
    slots = connector_scene.slot_centres(cell.workpieces.plug, top)
    camera = _look_at(slots[1] + [0.0, 0.0, 0.45], slots[1], 0.0)
    depth, _, _ = tof.truth(scene.bodies(0.0, np.eye(4)), camera)
    u, v = np.rint(tof.lens.project(slots, camera)).astype(int).T
    assert np.allclose(depth[v, u], 0.45 + cell.workpieces.plug.connector.slot_depth_m, atol=1e-6)  # the slots' bottoms
    pins = connector_scene.pin_tips(cell.workpieces.plug, body, top)
    camera = _look_at(pins[1] + [0.0, 0.0, 0.4], pins[1], 0.0)
    depth, _, _ = tof.truth(scene.bodies(0.0, np.eye(4)), camera)
    u, v = np.rint(tof.lens.project(pins, camera)).astype(int).T
    assert np.allclose(depth[v, u], 0.4, atol=1e-6)  # the pins' tips
    centres = [slots[1], connector_scene.plug_face_frame(cell.workpieces.plug, body, top)[:3, 3]]
    for station, frame in plain.station_frames.items():  # every station from 1.5 m: identical but at the connector
        camera = _look_at(frame[:3, 3] + [1.5, 0.3, 0.6], frame[:3, 3], 0.0)
        a, _ = tof.render(plain.bodies(0.0, np.eye(4)), camera)
        b, _ = tof.render(scene.bodies(0.0, np.eye(4)), camera)
        if station != body.station:
            assert np.array_equal(a, b), station
            continue
        a, _, _ = tof.truth(plain.bodies(0.0, np.eye(4)), camera)
        b, _, _ = tof.truth(scene.bodies(0.0, np.eye(4)), camera)
        with np.errstate(invalid="ignore"):  # inf - inf: neither hit anything
            changed = ~(np.abs(a - b) < 1e-9) & np.isfinite(a + b) | (np.isfinite(a) != np.isfinite(b))
        z = b[changed]
        hits = np.column_stack([tof.rays_x[changed] * z, tof.rays_y[changed] * z, z]) @ camera[:3, :3].T + camera[:3, 3]
        distance = np.min([np.linalg.norm(hits - c, axis=1) for c in centres], axis=0)
        assert changed.sum() > 5 and distance.max() < 0.05  # what changed is the connector itself


def test_bad_input_gives_a_clear_error(cell):
    c = cell.workpieces.plug.connector
    with pytest.raises(sf.FusionError, match="points within"):
        sf.fit_socket([], c, np.eye(4))
    with pytest.raises(sf.FusionError, match="points within"):
        sf.fit_plug([np.full((100, 3), np.nan)], c, np.eye(4))
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.uniform(-0.04, 0.04, (4000, 2)), rng.normal(0, 0.0005, 4000)])
    with pytest.raises(sf.FusionError, match="pins' tips"):
        sf.fit_plug([flat], c, np.eye(4))
    with pytest.raises(sf.FusionError, match="no slots"):
        sf.fit_socket([flat], c, np.eye(4))
    for pose in ([0.1, 0.2], [0, 0, 0, math.nan, 0, 0], "abc"):
        with pytest.raises(sf.FusionError):
            sf.tcp_matrix(pose)


def _evaluate(cell, seed: int, count: int) -> tuple[dict, dict, list[float]]:
    """Per-hole / per-pin errors (mm) of single-view and fused fits, the sets not fitted, yaw errors (deg)."""
    sets = ConnectorSets(cell, seed)
    c = cell.workpieces.plug.connector
    errors = {(kind, mode): [] for kind in ("slot", "pin") for mode in ("single", "fused")}
    failed = {key: 0 for key in errors}
    yaw_deg = []
    for index in range(count):
        s = sets.sample(index)
        for kind, views, fit, nominal, truth in (
                ("slot", s.socket_views, sf.fit_socket, s.socket_nominal, s.slot_truth),
                ("pin", s.plug_views, sf.fit_plug, s.plug_nominal, s.pin_truth)):
            clouds = [sf.view_points(frame, tcp, s.camera_in_flange) for frame, tcp in views]
            for mode, used in (("single", clouds[:1]), ("fused", clouds)):
                try:
                    found = fit(used, c, nominal)
                except sf.FusionError:
                    failed[kind, mode] += 1
                    continue
                errors[kind, mode].extend(np.linalg.norm(found.positions - truth, axis=1) * 1000)
                if mode == "fused" and len(truth) > 1:
                    row = truth[-1] - truth[0]
                    yaw_deg.append(math.degrees(math.atan2(np.linalg.norm(np.cross(row, found.pose[:3, 0])),
                                                           row @ found.pose[:3, 0])))
    return errors, failed, yaw_deg


def _report(errors, failed, yaw_deg, count: int) -> dict:
    p95 = {}
    for (kind, mode), e in errors.items():
        e = np.array(e)
        p95[kind, mode] = float(np.percentile(e, 95)) if len(e) else math.inf
        print(f"{kind:4s} {mode:6s} sets {count - failed[kind, mode]}/{count} fitted  error mean "
              f"{e.mean() if len(e) else math.inf:.2f} mm  p95 {p95[kind, mode]:.2f} mm  max "
              f"{e.max() if len(e) else math.inf:.2f} mm")
    print(f"connector row direction (fused) error p95 {np.percentile(yaw_deg, 95):.3f} deg")
    return p95


def test_fused_slot_holes_and_pins_meet_the_bar_on_the_held_out_set(cell):
    errors, failed, yaw_deg = _evaluate(cell, HELD_OUT_SEED, SETS)
    p95 = _report(errors, failed, yaw_deg, SETS)
    assert failed["slot", "fused"] == 0 and failed["pin", "fused"] == 0  # a set not fitted is a failure
    assert p95["slot", "fused"] <= BAR_MM and p95["pin", "fused"] <= BAR_MM
    assert np.percentile(yaw_deg, 95) < math.degrees(cell.workpieces.plug.capture_twist_rad)  # within the chamfer's


def test_another_connector_is_a_cell_file_entry(tmp_path):
    """A 2-pin connector with other sizes, only by editing the cell file: found to the same bar."""
    text = DEFAULT_CELL.read_text()
    old = "connector = { pins = 3, pitch_m = 0.016, pin_width_m = 0.006, pin_length_m = 0.018, slot_width_m = 0.008"
    assert old in text
    path = tmp_path / "two_pin.toml"
    path.write_text(text.replace(old, "connector = { pins = 2, pitch_m = 0.022, pin_width_m = 0.007, "
                                      "pin_length_m = 0.015, slot_width_m = 0.0095"))
    other = load_cell(path)
    assert other.workpieces.plug.connector.pins == 2
    count = max(SETS // 4, 3)
    errors, failed, yaw_deg = _evaluate(other, HELD_OUT_SEED + 1, count)
    p95 = _report(errors, failed, yaw_deg, count)
    assert failed["slot", "fused"] == 0 and failed["pin", "fused"] == 0
    assert p95["slot", "fused"] <= BAR_MM and p95["pin", "fused"] <= BAR_MM
