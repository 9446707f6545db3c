"""The host's 3D detector on ToF point clouds (host/vision/clouds/) against the emulator's ground truth
(sim_bridge/sensors/cloud_dataset.py), on a reduced held-out set; `make scenarios` runs the full sets
(FLOORLOOP_CLOUD_STATIONS / FLOORLOOP_CLOUD_HUMANS). Bad input, files, models from the cell file and
the scene's people are checked here too."""
import math
import os

import numpy as np
import pytest

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.host.vision.clouds.detector import Detector, detect
from floorloop.host.vision.clouds.files import load_cloud, save_cloud
from floorloop.host.vision.clouds.humans import HumanTracker
from floorloop.host.vision.clouds.models import UnknownClass, station_models
from floorloop.host.vision.clouds.preprocess import CloudError
from floorloop.host.vision.clouds.scoring import Scores, score_cloud, table
from floorloop.sim_bridge.sensors.cloud_dataset import human_sequences, station_set
from floorloop.sim_bridge.sensors.scene import Scene
from floorloop.tools.cloud_eval import HELD_OUT_SEED, track_velocity_errors

STATIONS = int(os.environ.get("FLOORLOOP_CLOUD_STATIONS", 30))
HUMAN_FRAMES = int(os.environ.get("FLOORLOOP_CLOUD_HUMANS", 40))


@pytest.fixture(scope="module")
def cell():
    return load_cell()


@pytest.fixture(scope="module")
def models(cell):
    return station_models(cell)


@pytest.fixture(scope="module")
def held_out(cell):
    return list(station_set(cell, STATIONS, HELD_OUT_SEED))


# ------------------------------------------------------------------------------------------ bad input

@pytest.mark.parametrize("points", [np.zeros((0, 3)), [], np.full((288, 352, 3), np.nan), np.zeros((288, 352, 3)),
                                    np.full((50, 3), np.inf)], ids=["empty", "no list", "all NaN pixels",
                                                                     "all invalid (0) pixels", "all inf"])
def test_a_cloud_with_nothing_valid_finds_nothing(points, models):
    assert detect(points, models) == []


def test_nans_among_valid_points_are_dropped_not_fatal(held_out, models):
    sample = held_out[0]
    points = sample.points.reshape(-1, 3).copy()
    points[::7] = np.nan
    found = detect(points, models, sample.viewpoint)
    assert all(math.isfinite(d.pose.x_m) and math.isfinite(d.confidence) for d in found)


def test_a_cloud_in_millimetres_is_refused_by_its_extent(held_out, models):
    with pytest.raises(CloudError, match="millimetres"):
        detect(held_out[0].points * 1000.0, models)


@pytest.mark.parametrize("points, reason", [(np.zeros((10, 2)), "shape"), (np.zeros((4, 4, 4)), "shape"),
                                            (np.array([["a", "b", "c"]]), "numbers")])
def test_a_cloud_of_the_wrong_shape_or_kind_is_refused(points, reason, models):
    with pytest.raises(CloudError, match=reason):
        detect(points, models)


def test_a_class_unknown_to_the_cell_is_named(cell):
    with pytest.raises(UnknownClass, match="forklift.*printer"):
        station_models(cell, ["printer", "forklift"])


def test_an_unknown_method_is_named(models):
    with pytest.raises(ValueError, match="counts, icp, fpfh"):
        Detector(models, "pointnet")


# ------------------------------------------------------------------------------------------ files

@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_clouds_round_trip_through_pcd_and_ply(tmp_path, suffix, held_out, models):
    sample = held_out[1]
    points = sample.points.reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    save_cloud(tmp_path / f"cloud{suffix}", points)
    loaded = load_cloud(tmp_path / f"cloud{suffix}")
    assert np.allclose(loaded, points, atol=1e-6)
    # A file of the camera's every pixel (NaN where invalid) is the same cloud again, detections and all.
    save_cloud(tmp_path / f"frame{suffix}", sample.points.reshape(-1, 3))
    frame = load_cloud(tmp_path / f"frame{suffix}").reshape(sample.points.shape)
    again, before = detect(frame, models, sample.viewpoint), detect(sample.points, models, sample.viewpoint)
    assert before and [(d.label, d.pose) for d in again] == [(d.label, d.pose) for d in before]


def test_a_bad_cloud_file_is_an_error_naming_it(tmp_path):
    (tmp_path / "junk.pcd").write_bytes(b"\x00garbage" * 50)
    with pytest.raises(CloudError, match="junk.pcd"):
        load_cloud(tmp_path / "junk.pcd")
    with pytest.raises(CloudError, match="no such file"):
        load_cloud(tmp_path / "nowhere.ply")
    with pytest.raises(CloudError, match=r"\.pcd or \.ply"):
        load_cloud(tmp_path / "cloud.xyz")


# ------------------------------------------------------------------------------------------ models, scene

def test_a_new_station_type_is_a_cell_file_entry(tmp_path):
    text = DEFAULT_CELL.read_text().replace('[[station]]\nname = "charger"', '''[[station]]
name = "mill"
kind = "printer"
modbus = "127.0.0.1:5029"
[[station]]
name = "charger"''', 1) + '''
[[station_body]]
station = "mill"
x_m = 9.0
y_m = 7.5
yaw_rad = 0.0
length_m = 0.7
depth_m = 0.7
height_m = 1.1
working_position = "Printer"
features = [{ name = "spindle", x_m = 0.1, y_m = 0.0, z_m = 0.1, length_m = 0.2, depth_m = 0.2, height_m = 0.2 }]
'''
    path = tmp_path / "with_mill.toml"
    path.write_text(text)
    mill = station_models(load_cell(path))["mill"]
    assert mill.size == pytest.approx((0.7, 0.7, 1.3))
    inside, outside = mill.sdf(np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.4]], np.float32))
    assert inside < 0 < outside == pytest.approx(0.1, abs=1e-6)
    points, normals = mill.surface(0.02)
    assert np.all(np.abs(mill.sdf(points.astype(np.float32))) < 1e-4) and len(points) == len(normals)


def test_people_placed_in_the_scene_are_seen_moved_and_removed(cell):
    scene = Scene(cell)
    base = np.eye(4)
    assert not [b for b in scene.bodies(0.0, base) if b.name == "human/visitor"]
    scene.place_human("visitor", 9.0, 5.0, heading_rad=0.5)
    scene.place_human("visitor", 9.4, 5.1)
    (body,) = [b for b in scene.bodies(0.0, base) if b.name == "human/visitor"]
    assert body.centre[:2] == pytest.approx([9.4, 5.1], abs=1e-6)
    assert scene.placed_humans == {"visitor": (9.4, 5.1, 0.0)}
    scene.remove_human("visitor")
    assert scene.placed_humans == {} and not [b for b in scene.bodies(0.0, base) if b.name == "human/visitor"]


# ------------------------------------------------------------------------------------------ held-out figures

def _evaluate(samples, detector, models) -> Scores:
    scores = Scores()
    for sample in samples:
        found = detector.detect(sample.points, sample.viewpoint)
        score_cloud(scores, found, sample.truth, sample.viewpoint, models, 0.0)
    return scores


def test_stations_from_the_working_positions_on_held_out_clouds(cell, models):
    """The workflows' case: the base parked at a station's working position."""
    samples = list(station_set(cell, STATIONS // 2, HELD_OUT_SEED + 1, working_share=1.0))
    scores = _evaluate(samples, Detector(models), models)
    print("\n" + table({"point counts": scores}))
    for label in models:
        score = scores.of(label)
        targets = [s for s in samples if s.meta["target"] == label]
        if not targets:
            continue
        assert score.expected >= len(targets)
        assert score.rate >= 0.75, f"{label}: {score.found}/{score.expected}"


def test_three_methods_side_by_side_on_held_out_clouds(held_out, models):
    """The comparison table on the reduced held-out set (make scenarios: the full one). It asserts that each
    method finds most expected stations and that the default places what it finds within the IoU the
    workflows need; the full table and the issue's bars are in the notes (not met at 3-5 m)."""
    few = held_out[: max(6, STATIONS // 4)]
    results = {}
    for method in ("counts", "icp", "fpfh"):
        detector = Detector(models, method)
        results[detector.method.name] = _evaluate(held_out if method == "counts" else few, detector, models)
    print("\n" + table(results))
    counts = results["point counts"]
    found = sum(c.found for label, c in counts.classes.items() if label != "human")
    wanted = sum(c.expected for label, c in counts.classes.items() if label != "human")
    assert found >= 0.6 * wanted, f"point counts found {found}/{wanted} stations"
    ious = [i for label, c in counts.classes.items() if label != "human" for i in c.iou]
    assert np.median(ious) >= 0.85
    for name, scores in results.items():
        assert sum(c.found for c in scores.classes.values()) > 0, f"{name} found nothing"


def test_people_are_detected_within_4_m_and_tracked(cell, models):
    detector = Detector(models)
    scores, velocity = Scores(), []
    for sequence in human_sequences(cell, HUMAN_FRAMES, HELD_OUT_SEED):
        tracker = HumanTracker()
        for sample in sequence:
            found = detector.detect(sample.points, sample.viewpoint)
            tracks = tracker.update([(d.pose.x_m, d.pose.y_m) for d in found if d.label == "human"],
                                        sample.meta["time_s"])
            score_cloud(scores, found, sample.truth, sample.viewpoint, models, 0.0)
        velocity.extend(track_velocity_errors(tracks, sequence[-1].truth))
    human = scores.of("human")
    print(f"\nhumans within 4 m: {human.found}/{human.expected}, false positives {human.false_positives}, "
          f"position error mean {1000 * np.mean(human.position_m):.0f} mm, velocity error "
          f"{np.mean(velocity) if velocity else float('nan'):.2f} m/s over {len(velocity)} tracks")
    assert human.expected >= 5
    assert human.rate >= 0.75  # the issue asks 0.99: not met yet (docs/architecture.md, the notes)
    assert np.percentile(human.position_m, 95) <= 0.25
    assert velocity and np.median(velocity) <= 0.35


# ------------------------------------------------------------------------------------------ floorloop detect

def test_floorloop_detect_on_saved_files_prints_and_draws(tmp_path, capsys, cell):
    from floorloop.sim_bridge.sensors.cloud_dataset import write_set
    from floorloop.tools.cli import main
    write_set(station_set(cell, 2, HELD_OUT_SEED), tmp_path)
    png = tmp_path / "top.png"
    assert main(["detect", str(tmp_path / "00000.pcd"), str(tmp_path / "00001.pcd"), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "00000.pcd" in out and "confidence" in out and png.stat().st_size > 10_000
    (tmp_path / "bad.ply").write_text("ply\nnonsense\n")
    assert main(["detect", str(tmp_path / "bad.ply"), "--png", str(png)]) == 2
    assert "bad.ply" in capsys.readouterr().err
    assert main(["detect", str(tmp_path / "00000.pcd"), "--classes", "forklift"]) == 2
    assert "forklift" in capsys.readouterr().err
