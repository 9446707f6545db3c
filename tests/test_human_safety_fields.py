"""People on the MiR's side and the bases' safety fields (issue 16; cells/human_specs.py, sim_bridge/humans.py,
sim_bridge/mir/safety_fields.py, sim_bridge/cell_bases.py): a person walking into the base's path slows it and
stops it, it drives on once they have gone; a person who stays is planned around; two bases sent across each
other's paths stop for each other and both arrive; people are placed and removed at run time by the
manipulator's zenoh verb, and bad specs get a clear error.

Driven through the real interfaces only (the host's MirClient and plain httpx on the emulated REST API, zenoh for
the verb); every distance is the emulator's truth (outline to outline, measured on its clock every 20 ms).
FLOORLOOP_HUMAN_FIELD_TRIALS (make scenarios) adds crossing trials at other timings."""
import json
import math
import os
import socket
import threading
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh
from waiting import wait_for

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellFileError, load_cell
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.host.drivers.mir import MirClient, auth_header
from floorloop.host.vision.scan_identification import scan_points_world
from floorloop.sim_bridge.cell_bases import CellBases
from floorloop.sim_bridge.clock import SimClock
from floorloop.sim_bridge.emulated_secrets import sim_mir_password
from floorloop.sim_bridge.humans import Humans

SPEED = 5.0  # sim seconds per wall second
GOAL = (12.5, 1.5, 0.0)  # east along y = 1.5 from the [mir] base's start (8.0, 1.5)
CROSSING_TRIALS = int(os.environ.get("FLOORLOOP_HUMAN_FIELD_TRIALS", "0"))


def write_cell(tmp_path: Path, extra: str, name: str = "floor") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(DEFAULT_CELL.read_text() + extra)
    return path


@pytest.mark.parametrize("entry, key, reason", [
    ('name = "v"\nspeed_m_s = 1.0\n', "[[human_walk]] v waypoints", "missing: give waypoints"),
    ('name = "v"\nwaypoints = []\n', "[[human_walk]] v waypoints", "missing: give waypoints"),
    ('name = "v"\nwaypoints = [[1.0, 2.0, 3.0]]\n', "[[human_walk]] v waypoints[0]", "is [x_m, y_m]"),
    ('name = "v"\nwaypoints = [[20.0, 2.0]]\n', "[[human_walk]] v waypoints[0]", "off the MiR's map"),
    ('name = "v"\nwaypoints = [[9.0, 2.0]]\nloop = true\n', "[[human_walk]] v loop", "two or more"),
    ('name = "v"\nwaypoints = [[9.0, 2.0]]\nspeed_m_s = 12.0\n', "[[human_walk]] v speed_m_s", "a person's speed"),
    ('name = "v"\nwaypoints = [[9.0, 2.0]]\nrandom = { x_min_m = 7.0, x_max_m = 9.0, y_min_m = 3.0, y_max_m = 5.0 }\n',
     "[[human_walk]] v random", "not both"),
    ('name = "operator"\nwaypoints = [[9.0, 2.0]]\n', "[[human_walk]] operator name", "another [[human]]"),
    ('name = "a b"\nwaypoints = [[9.0, 2.0]]\n', "[[human_walk]] a b name", "letters, digits"),
    ('name = "v"\nwaypoints = [[9.0, 2.0]]\npace = 1.0\n', "[[human_walk]] v pace", "unknown key"),
])
def test_bad_human_walks_are_refused_naming_the_key(tmp_path, entry, key, reason):
    with pytest.raises(CellFileError) as error:
        load_cell(write_cell(tmp_path, "\n[[human_walk]]\n" + entry))
    assert error.value.key == key and reason in error.value.reason, str(error.value)


def test_bad_safety_fields_and_a_human_without_a_path_are_refused(tmp_path):
    with pytest.raises(CellFileError, match=r"\[mir_safety\] brake_decel_m_s2: must be positive"):
        load_cell(write_cell(tmp_path, "\n[mir_safety]\nbrake_decel_m_s2 = 0.0\n"))
    with pytest.raises(CellFileError, match=r"\[\[human\]\] v path: missing key"):  # issue 15's section, checked too
        load_cell(write_cell(tmp_path, '\n[[human]]\nname = "v"\nspeed_m_s = 1.0\n'))
    cell = load_cell()
    assert cell.people.safety.enabled and cell.people.walks == ()  # the default: the fields on, nobody extra
    fields = cell.people.safety
    print(f"\nprotective field ahead: {fields.protective_length_m(0.0):.2f} m standing, "
          f"{fields.protective_length_m(0.3):.2f} m at 0.3 m/s, {fields.protective_length_m(1.0):.2f} m at 1.0 m/s; "
          f"warning field {fields.warning_length_m(1.0):.2f} m at 1.0 m/s")
    assert fields.protective_length_m(1.0) > fields.protective_length_m(0.3) > fields.protective_length_m(0.0) > 0


def test_walks_are_seeded_and_keep_to_their_area(tmp_path):
    cell = load_cell(write_cell(tmp_path, "\n[[human_walk]]\nname = \"wanderer\"\nspeed_m_s = 1.2\nseed = 7\n"
                                          "random = { x_min_m = 7.0, x_max_m = 12.0, y_min_m = 3.5, y_max_m = 6.5 }\n"
                                          "\n[[human_walk]]\nname = \"visitor\"\nwaypoints = [[9.0, 3.0], [9.0, 6.0]]\n"
                                          "start_after_s = 2.0\n"))
    runs = []
    for _ in range(2):
        humans = Humans(cell, cell.sim.seed)
        track = []
        for _ in range(3000):  # 60 s in 20 ms steps
            humans.step(0.02)
            track.append((humans.state_dict()["wanderer"]["x_m"], humans.state_dict()["wanderer"]["y_m"]))
        runs.append((np.array(track), humans.state_dict()))
    track, state = runs[0]
    assert np.array_equal(runs[0][0], runs[1][0])  # the same seed and steps: the same walk
    walked = float(np.hypot(*np.diff(track, axis=0).T).sum())
    print(f"\nrandom walk: {walked:.1f} m in 60 s, x {track[:, 0].min():.2f}..{track[:, 0].max():.2f}, "
          f"y {track[:, 1].min():.2f}..{track[:, 1].max():.2f} (area 7-12 x 3.5-6.5, the body 0.5 m wide)")
    assert walked > 30.0 and track[:, 0].min() >= 7.25 and track[:, 0].max() <= 11.75
    assert track[:, 1].min() >= 3.75 and track[:, 1].max() <= 6.25
    assert (state["visitor"]["x_m"], state["visitor"]["y_m"], state["visitor"]["walking"]) == (9.0, 6.0, False)
    assert state["operator"]["kind"] == "loop" and state["operator"]["walking"]  # [[human]] walks on the clock too


class Floor:
    """The cell's bases (CellBases: the same MiR emulator `floorloop sim` runs) on a clock SPEED times real time."""

    def __init__(self, cell_path: Path | None = None):
        self.cell = load_cell(cell_path or DEFAULT_CELL)
        self.password = sim_mir_password(self.cell)
        self.clock = SimClock(SPEED, max_lag_s=SPEED, name="floor-clock")
        self.bases = CellBases(self.cell, self.clock, self.password, any_port=True)
        self.bases.add_scanners(self.cell.sim.seed)

    def __enter__(self):
        self.bases.start(self.clock)
        self.clock.start()
        return self

    def __exit__(self, *exc):
        self.clock.stop()
        self.bases.stop()

    def url(self, base: str = "mir") -> str:
        return self.bases.emulators[base].endpoints()["rest"]

    def client(self, base: str = "mir") -> MirClient:
        return MirClient(self.url(base), self.cell.mir.user, self.password)

    def status(self, base: str = "mir") -> dict:
        """GET /status with plain httpx, as any MiR client reads it."""
        reply = httpx.get(self.url(base) + "status", timeout=10,
                          headers={"Authorization": auth_header(self.cell.mir.user, self.password)})
        assert reply.status_code == 200, reply.text
        return reply.json()

    def truth(self, base: str = "mir") -> dict:
        return self.bases.emulators[base].state_dict()

    def drive(self, goal, base: str = "mir") -> tuple[threading.Thread, dict]:
        """A move mission through the host's driver, on a thread; the result lands in the dict."""
        result = {}

        def run():
            with self.client(base) as mir:
                result["entry"] = mir.move_to_coordinate(*goal, timeout_s=240.0)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        return thread, result


def test_a_human_walking_into_the_path_stops_the_base_and_it_drives_on(capsys):
    with Floor() as floor:
        bases = floor.bases
        # 1) Someone walks into the aisle ahead and stands there: the base slows, stops short, waits.
        thread, result = floor.drive(GOAL)
        wait_for(lambda: floor.truth()["x_m"] > 8.3, "the base under way")
        bases.place_human({"name": "visitor", "waypoints": [[11.0, 3.5], [11.0, 1.5]], "speed_m_s": 1.0})
        wait_for(lambda: floor.truth()["safety"]["state"] == "warning", "the warning field", timeout_s=30)
        warned = floor.status()
        wait_for(lambda: floor.truth()["safety"]["held"], "the base standing for the person", timeout_s=30)
        held = floor.status()
        # The REST status as a MiR shows it: the mission still Executing (5), standing, the reason in mission_text.
        print(f"\nwarning field: state {warned['state_id']} {warned['state_text']!r}, {warned['velocity']['linear']:.2f}"
              f" m/s, {warned['mission_text']!r}\nstanding: state {held['state_id']} {held['state_text']!r}, "
              f"{held['velocity']['linear']:.2f} m/s, {held['mission_text']!r}")
        assert warned["state_id"] == 5 and "reduced speed" in warned["mission_text"]
        assert held["state_id"] == 5 and held["velocity"]["linear"] == 0.0 and "in the way" in held["mission_text"]
        # The person is in the base's laser scans (the scene the scanners render), where the truth has them.
        scanners = bases.scanners["mir"]
        at = bases.base_in_world("mir")
        points, _ = scan_points_world([scanners.scan(spec.name, at, 0.0, 1) for spec in floor.cell.laser.scanners])
        person = np.array([11.0, 1.5])
        on_person = int((np.abs(points - person) < [0.3, 0.2]).all(axis=1).sum())
        print(f"the base's scanners: {on_person} returns on the person at (11.0, 1.5)")
        assert on_person >= 5
        approach_m = bases.floor_state()["closest_m"]["mir|human/visitor"]  # placing them again measures afresh
        # 2) They walk off: the base drives on by itself and arrives.
        bases.place_human({"name": "visitor", "waypoints": [[11.0, 1.5], [11.0, 4.0]], "speed_m_s": 1.0})
        thread.join(timeout=120)
        assert result["entry"].finished_ok, result
        first = bases.floor_state()
        gap1 = min(approach_m, first["closest_m"]["mir|human/visitor"])
        # 3) Someone steps out right in front of the base at speed: a protective stop, shown on /status.
        thread, result = floor.drive((8.5, 1.5, math.pi))
        wait_for(lambda: floor.truth()["linear_m_s"] > 0.9 and abs(math.remainder(floor.truth()["heading_rad"] - math.pi, math.tau)) < 0.05,
                 "the base at speed, back west", timeout_s=60)
        ahead = floor.truth()["x_m"] - 0.445 - 0.55 - 0.29  # its outline 0.55 m ahead of the front edge (the field: 0.65 m)
        bases.place_human({"name": "visitor", "waypoints": [[ahead, 1.5]]})
        wait_for(lambda: floor.truth()["safety"]["state"] == "protective", "the protective stop", timeout_s=10)
        wait_for(lambda: floor.truth()["linear_m_s"] == 0.0, "the base braked to a stop", timeout_s=10)
        stopped = floor.status()
        print(f"protective stop: state {stopped['state_id']} {stopped['state_text']!r}, "
              f"{stopped['velocity']['linear']:.2f} m/s, {stopped['mission_text']!r}")
        assert stopped["state_id"] == 5 and stopped["mission_text"].startswith("Protective stop")
        bases.humans.remove("visitor")
        thread.join(timeout=120)
        assert result["entry"].finished_ok, result
        state = bases.floor_state()
        safety = floor.truth()["safety"]
        print(f"closest the base came to the person: {gap1:.3f} m walking in, standing and walking off, "
              f"{state['closest_m']['mir|human/visitor']:.3f} m stepping out in front (outline to outline, the truth); "
              f"contacts {state['contacts']}; protective stops {safety['protective_stops']}")
        assert not state["contacts"] and gap1 > 0.0 and state["closest_m"]["mir|human/visitor"] > 0.0
    out = capsys.readouterr().out
    with capsys.disabled():
        print(out, end="")


def test_a_person_who_stays_in_the_way_is_planned_around(capsys):
    with Floor() as floor:
        floor.bases.place_human({"name": "stayer", "waypoints": [[11.0, 1.5]]})
        thread, result = floor.drive(GOAL)
        wait_for(lambda: floor.truth()["safety"]["held"], "the base standing for the person", timeout_s=60)
        thread.join(timeout=180)
        assert result["entry"].finished_ok, result
        truth, floor_state = floor.truth(), floor.bases.floor_state()
        error_m = math.hypot(truth["x_m"] - GOAL[0], truth["y_m"] - GOAL[1])
        print(f"\nplanned around a person standing in the way: {truth['safety']['replans']} re-plan(s), "
              f"{truth['safety']['backoffs']} back-off(s); arrived {error_m:.3f} m from the goal; closest "
              f"{floor_state['closest_m']['mir|human/stayer']:.3f} m; contacts {floor_state['contacts']}")
        assert truth["safety"]["replans"] >= 1 and error_m < 0.1 and not floor_state["contacts"]
    out = capsys.readouterr().out
    with capsys.disabled():
        print(out, end="")


CROSSROADS = """
[[mir.map.obstacle]]
name = "rack west"
x_min_m = 8.6
x_max_m = 10.3
y_min_m = 2.6
y_max_m = 4.4
[[mir.map.obstacle]]
name = "rack east"
x_min_m = 11.7
x_max_m = 12.6
y_min_m = 2.6
y_max_m = 3.2
"""


def crossroads_cell(tmp_path: Path, b_start_y: float) -> Path:
    """Another cell: the default with two racks making a crossroads at (11, 1.5) and a second base coming
    down the aisle between them (x = 11) while the [mir] base drives east along y = 1.5."""
    text = DEFAULT_CELL.read_text()
    marker = '[[mir.map.position]]\nname = "Home"'
    text = text.replace(marker, CROSSROADS.lstrip() + marker, 1)
    free = []
    for _ in range(2):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        free.append(s)
    ports = [s.getsockname()[1] for s in free]
    for s in free:
        s.close()
    text += (f'\n[[mir_base]]\nname = "mir_b"\nrest = "127.0.0.1:{ports[0]}"\nmodbus = "127.0.0.1:{ports[1]}"\n'
             f"start = {{ x_m = 11.0, y_m = {b_start_y}, heading_rad = -1.5708 }}\n")
    path = tmp_path / f"crossroads_{b_start_y:g}.toml"
    path.write_text(text)
    return path


def cross(tmp_path: Path, b_start_y: float) -> dict:
    with Floor(crossroads_cell(tmp_path, b_start_y)) as floor:
        floor.clock.pause()  # both missions queued before either base moves: the same start on the sim clock
        a, a_result = floor.drive(GOAL, "mir")
        b, b_result = floor.drive((11.0, 0.6, -math.pi / 2), "mir_b")
        for base in ("mir", "mir_b"):
            with floor.client(base) as mir:
                wait_for(lambda: mir.queue(), f"{base}'s mission queued", 30.0)
        floor.clock.resume()
        for thread in (a, b):
            thread.join(timeout=240)
        state = floor.bases.floor_state()
        return {"a": a_result.get("entry"), "b": b_result.get("entry"), "gap": state["closest_m"]["mir|base/mir_b"],
                "contacts": state["contacts"], "a_safety": floor.truth("mir")["safety"],
                "b_safety": floor.truth("mir_b")["safety"], "a_end": floor.truth("mir"), "b_end": floor.truth("mir_b")}


@pytest.mark.parametrize("b_start_y", [5.0, 4.5] + [4.0 + 0.1 * k for k in range(CROSSING_TRIALS)])
def test_two_bases_on_crossing_paths_stop_for_each_other_and_both_arrive(tmp_path, capsys, b_start_y):
    """5.0: mir_b reaches the crossing after the [mir] base and waits for it; 4.5: both reach it together."""
    run = cross(tmp_path, b_start_y)
    print(f"\ncrossroads, mir_b from y = {b_start_y:g}: closest {run['gap']:.3f} m between the bases (outline to "
          f"outline, the truth); contacts {run['contacts']}; protective stops mir {run['a_safety']['protective_stops']}, "
          f"mir_b {run['b_safety']['protective_stops']}; re-plans {run['a_safety']['replans']}/{run['b_safety']['replans']}, "
          f"back-offs {run['a_safety']['backoffs']}/{run['b_safety']['backoffs']}; stood for the other "
          f"{run['a_safety']['holds']}/{run['b_safety']['holds']} times; arrived: "
          f"mir {run['a'].state if run['a'] else None}, mir_b {run['b'].state if run['b'] else None}")
    assert not run["contacts"] and run["gap"] > 0.0
    # they met: one stood for the other (else the paths never crossed in time and nothing was tested)
    stood = sum(run[k]["holds"] + run[k]["protective_stops"] for k in ("a_safety", "b_safety"))
    assert stood >= 1, "neither base stood for the other: the crossing was not tested"
    assert run["a"] is not None and run["a"].finished_ok and run["b"] is not None and run["b"].finished_ok
    for end, goal in ((run["a_end"], GOAL), (run["b_end"], (11.0, 0.6))):
        assert math.hypot(end["x_m"] - goal[0], end["y_m"] - goal[1]) < 0.1
    out = capsys.readouterr().out
    with capsys.disabled():
        print(out, end="")


WANDERERS = "".join(f"""
[[human_walk]]
name = "w{k}"
random = {{ x_min_m = 7.0, x_max_m = 13.0, y_min_m = 0.4, y_max_m = 6.8 }}
speed_m_s = 1.0
seed = {{seed}}{k}
""" for k in range(3))


@pytest.mark.skipif(not CROSSING_TRIALS, reason="make scenarios (FLOORLOOP_HUMAN_FIELD_TRIALS): 20-30 s a run")
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_base_on_errands_among_people_walking_at_random(tmp_path, capsys, seed):
    """Three people walking at random where the base drives four errands twice (and the cell's operator on his loop)."""
    with Floor(write_cell(tmp_path, WANDERERS.replace("{seed}", str(seed)), f"wanderers_{seed}")) as floor:
        for goal in [(12.5, 1.5, 0.0), (12.0, 5.5, math.pi / 2), (9.0, 4.2, math.pi), (8.5, 1.5, 0.0)] * 2:
            thread, result = floor.drive(goal)
            thread.join(timeout=240)
            assert result["entry"].finished_ok, (goal, result)
        state, safety = floor.bases.floor_state(), floor.truth()["safety"]
    closest = min(v for k, v in state["closest_m"].items() if k.startswith("mir|human/"))
    print(f"\nseed {seed}: 8 errands done in {floor.truth()['sim_time_s']:.0f} s of sim time; closest to a person "
          f"{closest:.3f} m (outline to outline, the truth); contacts of the moving base {state['contacts']}; people "
          f"walking into the base {state['walked_into']}; protective stops {safety['protective_stops']}, "
          f"re-plans {safety['replans']}, back-offs {safety['backoffs']}")
    assert not state["contacts"]
    out = capsys.readouterr().out
    with capsys.disabled():
        print(out, end="")


def test_people_are_placed_and_removed_by_the_zenoh_verb(capsys):
    """The manipulator process's control verbs (what `floorloop sim` serves), over zenoh."""
    from floorloop.sim_bridge.manipulator import ManipulatorCell

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    s.close()
    emulator_session = zenoh.open(zenoh_config(listen=[endpoint]))
    cell = ManipulatorCell(load_cell(), ports="any", sensors=False)
    cell.start(emulator_session, "humans")
    client = zenoh.open(zenoh_config(connect=[endpoint]))

    def ask(verb: str, payload) -> dict:
        options = {} if payload is None else {"payload": payload if isinstance(payload, bytes) else json.dumps(payload)}
        for reply in client.get(zenoh_keys.manipulator_control("humans", verb), timeout=5.0, **options):
            return json.loads(reply.ok.payload.to_bytes())
        raise AssertionError(f"no answer to {verb}")

    try:
        wait_for(lambda: ask("state", None).get("ok"), "the manipulator's state over zenoh")
        answer = ask("human", {"name": "visitor", "waypoints": [[9.0, 5.0], [12.0, 5.0]], "speed_m_s": 1.2, "loop": True})
        assert answer == {"ok": True, "human": "visitor"}
        moved = wait_for(lambda: (h := ask("state", None)["floor"]["humans"].get("visitor")) and h["x_m"] > 9.5 and h,
                         "the visitor walking")
        print(f"\nplaced by the verb: visitor at ({moved['x_m']:.2f}, {moved['y_m']:.2f}), {moved['kind']}")
        bad = {
            "no waypoints": {"name": "v2", "speed_m_s": 1.0},
            "empty waypoints": {"name": "v2", "waypoints": []},
            "off the map": {"name": "v2", "waypoints": [[99.0, 1.0]]},
            "a string": b'"visitor"',
            "not JSON": b"\x00\xffgarbage{",
            "NaN": b'{"name": "v2", "waypoints": [[NaN, 1.0]]}',
            "nothing": None,
            "a number for a name": {"name": 3, "waypoints": [[9.0, 5.0]]},
            "a huge number": b'{"name": "v2", "waypoints": [[1e999, 1.0]]}',
        }
        for what, payload in bad.items():
            reply = ask("human", payload)
            print(f"human, {what}: {reply}")
            assert reply["ok"] is False and reply["error"], what
        assert "waypoints" in ask("human", bad["no waypoints"])["error"]
        for payload in (None, b"[]", {"name": "nobody"}):
            reply = ask("human_remove", payload)
            print(f"human_remove {payload!r}: {reply}")
            assert reply["ok"] is False and reply["error"]
        for k in range(300):  # a flood of garbage and truncated tables: every one answered, nothing lost
            reply = ask("human", b'{"name": "v3", "waypoints": [[9.0, 5' if k % 2 else bytes([k % 256]) * 64)
            assert reply["ok"] is False
        assert ask("state", None)["floor"]["humans"]["visitor"]["kind"] == "loop"
        assert ask("human_remove", {"name": "visitor"}) == {"ok": True}
        state = ask("state", None)
        assert "visitor" not in state["floor"]["humans"] and "operator" in state["floor"]["humans"]
        assert state["mir"]["state_id"] in (3, 4, 5)  # the base runs on
    finally:
        client.close()
        cell.stop()
        emulator_session.close()
    out = capsys.readouterr().out
    with capsys.disabled():
        print(out, end="")
