"""One clock for every emulated device: `floorloop sim` (robots' world and, in its own process, the
mobile manipulator) is paused, and the UR5e's RTDE timestamp (the real ur_rtde receive client), the
MiR's uptime (REST GET /api/v2.0.0/status) and the gripper's fingers (commanded to close over Modbus
RTU, paused mid-motion; their width from the manipulator's state on zenoh) stand still; step?n=N then
moves each of them on by N physics steps' worth of sim time, to within one device period, and after
resume they run on."""
import json
import threading

import pytest
import rtde_receive
from waiting import wait_for

from floorloop.cells import zenoh_keys
from floorloop.host.drivers.gripper import RobotiqGripperDriver
from floorloop.host.drivers.mir import MirClient
from floorloop.tools.cell_session import emulated_cell

N_STEPS = 1500
UR_PERIOD_S = 0.002
MIR_PERIOD_S = 0.05
GRIPPER_PERIOD_S = 0.005
STANDING_WALL_S = 0.5


@pytest.fixture(scope="module")
def sim():
    with emulated_cell(cameras=False) as (sim, _):
        yield sim


def manipulator_state(sim) -> dict:
    for reply in sim.session.get(zenoh_keys.manipulator_control(sim.cell_name, "state"), timeout=5.0):
        return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError("no manipulator state")


def followed_to(sim, time_s: float) -> dict:
    """The manipulator's state once its clock has followed the runner's to time_s and its devices have
    stepped there: two reads agree (a read during the tick can show the new time with a device's old
    state: the gripper 0.1 mm short once)."""
    def settled() -> dict | None:
        first = manipulator_state(sim)
        if first["clock"]["time_s"] < time_s - 1e-9:
            return None
        again = manipulator_state(sim)
        standing = ("gripper", "width_m"), ("mir", "sim_time_s")
        return again if all(again[a][b] == first[a][b] for a, b in standing) else None

    return wait_for(settled, f"the manipulator's clock to reach {time_s:.3f} s and its devices to stand")


def standing_rtde_time(receive, time_s: float) -> float:
    """The RTDE timestamp the stream stands at, within one period of time_s (the controller steps in
    whole 2 ms cycles): read twice STANDING_WALL_S apart until both reads agree, since a packet already
    on its way when the clock stopped may first show the cycle before."""
    def standing() -> float | None:
        first_s = receive.getTimestamp()
        threading.Event().wait(STANDING_WALL_S)
        timestamp_s = receive.getTimestamp()
        return timestamp_s if timestamp_s == first_s and abs(timestamp_s - time_s) <= UR_PERIOD_S + 1e-9 else None

    return wait_for(standing, f"the RTDE timestamp to stand near {time_s:.3f} s")


def test_pause_and_step_reach_the_ur_the_mir_and_the_gripper(sim):
    devices = sim.endpoints["manipulator"]
    receive = rtde_receive.RTDEReceiveInterface(devices["ur_host"])
    mir = MirClient(devices["mir_rest"], devices["mir_user"], devices["mir_password"])
    gripper = RobotiqGripperDriver(devices["gripper_serial"])
    gripper.connect()
    closing = None
    try:
        gripper.activate()
        # Closing at the slowest speed (20 mm/s) takes 4.25 s: long enough to pause it on the way.
        closing = threading.Thread(target=gripper.grip, kwargs={"speed_m_s": 0.02, "timeout_s": 120.0})
        closing.start()
        wait_for(lambda: manipulator_state(sim)["gripper"]["width_m"] < 0.07, "the fingers to be closing")

        paused_at_s = sim.control("pause")["t_s"]
        state = followed_to(sim, paused_at_s)
        ur_s = standing_rtde_time(receive, paused_at_s)
        uptime_s, width_m, mir_s = mir.status().uptime_s, state["gripper"]["width_m"], state["mir"]["sim_time_s"]
        threading.Event().wait(STANDING_WALL_S)
        still = manipulator_state(sim)
        ur_still_s, uptime_still_s = receive.getTimestamp(), mir.status().uptime_s
        print(f"paused at sim {paused_at_s:.3f} s; after {STANDING_WALL_S} s of wall time: RTDE timestamp "
              f"{ur_s:.3f} -> {ur_still_s:.3f} s, MiR uptime {uptime_s:.0f} -> {uptime_still_s:.0f} s (sim "
              f"{mir_s:.3f} -> {still['mir']['sim_time_s']:.3f} s), gripper {width_m * 1000:.3f} -> "
              f"{still['gripper']['width_m'] * 1000:.3f} mm, manipulator clock {still['clock']['time_s']:.3f} s")
        assert still["clock"]["paused"] and still["clock"]["source"] == "followed"
        assert ur_still_s == ur_s and uptime_still_s == uptime_s
        assert still["mir"]["sim_time_s"] == mir_s and still["gripper"]["width_m"] == width_m
        assert abs(ur_s - paused_at_s) <= UR_PERIOD_S and abs(mir_s - paused_at_s) <= MIR_PERIOD_S

        stepped_to_s = sim.control(f"step?n={N_STEPS}")["t_s"]
        expected_s = stepped_to_s - paused_at_s  # N physics steps of the robots' world
        stepped = followed_to(sim, stepped_to_s)
        ur_standing_s = standing_rtde_time(receive, stepped_to_s)
        ur_moved_s = ur_standing_s - ur_s
        mir_moved_s = stepped["mir"]["sim_time_s"] - mir_s
        uptime_moved_s = mir.status().uptime_s - uptime_s
        closed_m = width_m - stepped["gripper"]["width_m"]
        speed_m_s = stepped["gripper"]["speed_m_s"]
        print(f"step?n={N_STEPS}: the world moved {expected_s:.4f} s; RTDE timestamp {ur_moved_s:.4f} s, MiR sim "
              f"time {mir_moved_s:.4f} s (uptime {uptime_moved_s:+.0f} s), gripper closed {closed_m * 1000:.3f} mm "
              f"(at {speed_m_s * 1000:.0f} mm/s: {speed_m_s * expected_s * 1000:.3f} mm)")
        assert expected_s == pytest.approx(N_STEPS * 0.001, abs=1e-9)
        assert abs(ur_moved_s - expected_s) <= UR_PERIOD_S
        assert abs(mir_moved_s - expected_s) <= MIR_PERIOD_S
        assert abs(uptime_moved_s - round(expected_s)) <= 1  # the REST uptime counts whole seconds
        assert abs(closed_m - speed_m_s * expected_s) <= speed_m_s * GRIPPER_PERIOD_S + 1e-9

        sim.control("resume")
        wait_for(lambda: receive.getTimestamp() > ur_standing_s + 0.5, "the RTDE timestamp to run on")
        closing.join(timeout=60)
        final = manipulator_state(sim)
        print(f"resumed: gripper closed to {final['gripper']['width_m'] * 1000:.3f} mm, "
              f"clock {final['clock']['time_s']:.3f} s, paused {final['clock']['paused']}")
        assert not closing.is_alive() and final["gripper"]["width_m"] == pytest.approx(0.0, abs=1e-4)
    finally:
        sim.control("resume")
        if closing is not None:
            closing.join(timeout=60)
        gripper.close()
        receive.disconnect()
