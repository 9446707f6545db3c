"""The emulator's control keys refuse what would wreck it (issue 11, "Zenoh, secured"): non-finite
numbers in a fault or a parameter (Infinity latency would cut a robot off for good), a step too
large, a step that holds the sim's lock while it runs; and one device whose step raises does not
stop the clock that every other device steps on."""
import json
import threading
import time

import pytest
import zenoh

from floorloop.cells import zenoh_keys
from floorloop.cells.description import load_cell
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.sim_bridge.clock import SimClock
from floorloop.sim_bridge.control import declare_control, number, parse_json
from floorloop.sim_bridge.manipulator import ManipulatorCell
from floorloop.sim_bridge.robots.world import World
from floorloop.sim_bridge.runner import MAX_STEPS_PER_QUERY, SimRunner


@pytest.fixture
def runner():
    world = World(load_cell(), ports="any")
    runner = SimRunner(world, "checks", clock="lockstep")
    runner.pacer.pause()
    yield runner
    world.close()


@pytest.mark.parametrize("text", ['{"kind": "link", "robot_id": 1, "latency_s": Infinity}',
                                  '{"kind": "link", "robot_id": 1, "loss": NaN}',
                                  '{"kind": "link", "robot_id": 1, "latency_s": -Infinity}',
                                  '{"kind": "link", "robot_id": 1, "latency_s": 1e999}',
                                  '{"kind": "x", "nested": [{"v": NaN}]}'])
def test_non_finite_numbers_are_refused(text):
    with pytest.raises(ValueError):
        parse_json(text)


def test_a_fault_with_infinite_latency_is_refused_and_the_robot_stays_reachable(runner):
    bad = b'{"kind": "link", "robot_id": 1, "latency_s": Infinity}'
    with pytest.raises(ValueError, match="Infinity"):
        runner.control("fault", {}, bad)
    assert runner.control("fault", {}, json.dumps({"kind": "link", "robot_id": 1, "latency_s": 0.01}).encode())["ok"]


@pytest.mark.parametrize("params", [{"n": "nan"}, {"n": "inf"}, {"n": "0"}, {"n": "-5"}, {"n": "2.5"},
                                    {"n": str(MAX_STEPS_PER_QUERY + 1)}])
def test_step_counts_out_of_bounds_are_refused(runner, params):
    t0 = runner.world.time_s
    with pytest.raises(ValueError):
        runner.control("step", params)
    assert runner.world.time_s == t0


@pytest.mark.parametrize("factor", ["nan", "inf", "-1", "0", "1e9"])
def test_speed_factors_out_of_bounds_are_refused(runner, factor):
    with pytest.raises(ValueError):
        runner.control("speed", {"factor": factor})
    assert runner.pacer.speed_factor == 1.0


def test_number_reads_bounded_parameters():
    assert number({"n": "7"}, "n", 1, 10, int) == 7
    assert number({}, "n", 1, 10, int, default=1) == 1
    with pytest.raises(ValueError):
        number({}, "factor", 0.0, 10.0)


def test_a_long_step_leaves_the_lock_free_between_chunks(runner):
    """A step of many physics steps runs in chunks: another thread waits for the sim's lock for at
    most one chunk, not for the whole step."""
    steps = 100_000  # the most one query may ask for
    waits: list[float] = []
    done = threading.Event()

    def contend():
        while not done.is_set():
            started = time.perf_counter()
            with runner.lock:
                waits.append(time.perf_counter() - started)
            time.sleep(0.001)

    contender = threading.Thread(target=contend)
    contender.start()
    started = time.perf_counter()
    try:
        reply = runner.control("step", {"n": str(steps)})
    finally:
        done.set()
        contender.join()
    took = time.perf_counter() - started
    print(f"step?n={steps}: {took:.2f} s; the lock was taken {len(waits)} times meanwhile, "
          f"longest wait {max(waits) * 1000:.1f} ms")
    assert reply["t_s"] == pytest.approx(steps * runner.world.dt_s)
    assert len(waits) > 10 and max(waits) < took / 4


def test_a_failing_device_is_marked_and_the_others_step_on(caplog):
    clock = SimClock()
    stepped = []
    clock.add("good", 0.01, lambda dt_s: stepped.append(clock.time_s))

    def broken(dt_s: float) -> None:
        raise RuntimeError("a bug in a device model")

    clock.add("broken", 0.005, broken)
    clock.step(0.1)
    clock.step(0.1)
    assert len(stepped) == 20 and clock.time_s == pytest.approx(0.2)
    assert clock.state_dict()["failed_devices"] == {"broken": "RuntimeError: a bug in a device model"}
    assert sum("broken failed" in record.getMessage() for record in caplog.records) == 1  # logged once


def test_a_failed_device_shows_in_the_manipulators_state():
    cell = ManipulatorCell(load_cell(), ports="any")
    cell.clock.add("flaky", 0.01, lambda dt_s: 1 / 0)
    cell.clock.step(0.2)
    state = cell.state_dict()
    print("manipulator clock state:", state["clock"])
    assert state["clock"]["failed_devices"] == {"flaky": "ZeroDivisionError: division by zero"}
    assert state["clock"]["time_s"] == pytest.approx(0.2)


def test_the_control_queryable_answers_non_finite_numbers_with_an_error(runner):
    """Through zenoh (one session that listens nowhere, querying its own queryable): a non-finite
    number in the payload or in any parameter, even one the verb does not read, gets {"ok": false}
    and changes nothing; the emulator answers the next query."""
    session = zenoh.open(zenoh_config())
    try:
        queryable = declare_control(session, lambda verb: zenoh_keys.sim_control("checks", verb), runner.control)

        def ask(selector: str, payload: str | None = None) -> dict:
            options = {"payload": payload} if payload is not None else {}
            replies = [json.loads(r.ok.payload.to_bytes()) for r in session.get(selector, timeout=2.0, **options)
                       if r.ok is not None]
            assert len(replies) == 1, selector
            return replies[0]

        t0 = runner.world.time_s
        refused = [ask(zenoh_keys.sim_control("checks", "fault"), '{"kind": "link", "robot_id": 1, "latency_s": Infinity}'),
                   ask(zenoh_keys.sim_control("checks", "step") + "?n=inf"),
                   ask(zenoh_keys.sim_control("checks", "truth") + "?unused=nan")]
        for reply in refused:
            print("refused:", reply)
            assert reply["ok"] is False and "finite" in reply["error"]
        assert runner.world.time_s == t0
        assert ask(zenoh_keys.sim_control("checks", "step") + "?n=2")["ok"]
        queryable.undeclare()
    finally:
        session.close()
