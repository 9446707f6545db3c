"""The real ur_rtde 1.6.5 client against the UR5e emulator: every command of issue 6, faults, bad input.

ur_rtde hard-codes its ports, so the emulator gets its own loopback address. ur_rtde also holds the GIL
while it blocks, so the emulator runs in its own process (faults are injected over its stdin).

Not split: ur_rtde's ports are fixed, so every test shares the one emulator process (on a loopback
address of its own) that this module starts; a second module would need a second address and process.
"""
import math
import socket
import struct
import time

import numpy as np
import pytest

rtde_control = pytest.importorskip("rtde_control")
import dashboard_client  # noqa: E402
import rtde_io  # noqa: E402
import rtde_receive  # noqa: E402
from waiting import wait_for  # noqa: E402

from floorloop.sim_bridge.ur.emulator import UrEmulatorProcess, free_loopback_host  # noqa: E402
from floorloop.sim_bridge.ur.kinematics import forward_kinematics  # noqa: E402

HOST = free_loopback_host()  # ur_rtde hard-codes the ports: an address of its own
TIMEOUT_S = 20.0


@pytest.fixture(scope="module")
def emulator():
    process = UrEmulatorProcess(HOST, "--unlock-delay", "0.3", "--brake-release-time", "0.3")
    yield process
    process.close()


@pytest.fixture(scope="module")
def dashboard(emulator):
    client = dashboard_client.DashboardClient(HOST)
    client.connect()
    yield client
    client.disconnect()


@pytest.fixture(scope="module")
def receive(emulator):
    client = rtde_receive.RTDEReceiveInterface(HOST)
    yield client
    client.disconnect()


@pytest.fixture(scope="module")
def powered(dashboard, receive):
    """Dashboard power on and brake release, as a person at the pendant would."""
    assert receive.getRobotMode() == 3 and dashboard.robotmode() == "Robotmode: POWER_OFF"
    dashboard.powerOn()
    wait_for(lambda: receive.getRobotMode() == 5, "IDLE after power on")
    dashboard.brakeRelease()
    wait_for(lambda: receive.getRobotMode() == 7, "RUNNING after brake release")
    assert dashboard.robotmode() == "Robotmode: RUNNING"


@pytest.fixture(scope="module")
def control(powered):
    client = rtde_control.RTDEControlInterface(HOST)
    yield client
    client.disconnect()


@pytest.fixture(scope="module")
def io(emulator):
    client = rtde_io.RTDEIOInterface(HOST)
    yield client
    client.disconnect()


READY_Q = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]


def at_ready(control, receive):
    assert control.moveJ(READY_Q, 3.0, 10.0)
    return np.array(receive.getActualQ())


def test_receive_reports_the_controller_state(emulator, receive, powered):
    q = np.array(receive.getActualQ())
    assert np.allclose(receive.getActualTCPPose(), forward_kinematics(q), atol=1e-12)
    assert receive.getSafetyMode() == 1 and receive.getSafetyStatusBits() == 1
    assert not receive.isProtectiveStopped() and not receive.isEmergencyStopped()
    assert receive.getRobotStatus() & 1 == 1 and receive.getSpeedScaling() == 1.0
    first = receive.getTimestamp()
    wait_for(lambda: receive.getTimestamp() > first + 0.1, "the timestamp to advance")
    assert np.allclose(emulator.call("state_dict")["joints_rad"], q, atol=0.05)


def test_movej_reaches_the_target(control, receive):
    target = [0.4, -1.8, 1.7, -1.4, -1.6, 0.3]
    assert control.isProgramRunning()
    assert control.moveJ(target, 2.0, 4.0)
    assert np.allclose(receive.getActualQ(), target, atol=1e-9)
    assert control.isSteady()


def test_movel_lands_on_the_target_and_on_fk_of_the_reported_joints(control, receive):
    at_ready(control, receive)
    target = np.array(receive.getActualTCPPose()) + [0.12, -0.08, -0.1, 0, 0, 0]
    assert control.moveL(target.tolist(), 0.3, 1.5)
    reported = np.array(receive.getActualTCPPose())
    fk = forward_kinematics(receive.getActualQ())
    fk_error_mm = np.linalg.norm(reported[:3] - fk[:3]) * 1000
    target_error_mm = np.linalg.norm(reported[:3] - target[:3]) * 1000
    print(f"moveL: reported TCP vs FK(reported q) {fk_error_mm:.6f} mm, vs commanded target {target_error_mm:.6f} mm")
    assert fk_error_mm < 0.1 and target_error_mm < 0.1
    assert np.allclose(reported[3:], target[3:], atol=1e-6)


def test_move_paths_visit_every_waypoint(control, receive):
    at_ready(control, receive)
    start = np.array(receive.getActualTCPPose())
    waypoints = [start + [0.05, 0, 0, 0, 0, 0], start + [0.05, 0.05, 0, 0, 0, 0], start + [0, 0.05, -0.05, 0, 0, 0]]
    assert control.moveL([list(w) + [0.25, 1.2, 0.0] for w in waypoints])
    assert np.allclose(receive.getActualTCPPose()[:3], waypoints[-1][:3], atol=1e-6)
    back = [list(w) + [0.25, 1.2, 0.02] for w in reversed(waypoints[:-1])] + [list(start) + [0.25, 1.2, 0.0]]
    assert control.moveL(back)
    assert np.allclose(receive.getActualTCPPose(), start, atol=1e-6)      # blended through, ends on the target
    joint_path = [READY_Q[:1] + [-1.8] + READY_Q[2:], [0.3] + READY_Q[1:]]
    assert control.moveJ([q + [1.0, 2.0, 0.0] for q in joint_path])
    assert np.allclose(receive.getActualQ(), joint_path[-1], atol=1e-9)


def test_async_move_reports_progress_and_stops_on_stopj(control, receive):
    at_ready(control, receive)
    target = [1.5] + READY_Q[1:]
    assert control.moveJ(target, 0.5, 1.0, True)
    wait_for(lambda: abs(receive.getActualQd()[0]) > 0.1, "the async move to run")
    assert control.getAsyncOperationProgress() >= 0 and not control.isSteady()
    control.stopJ(2.0)
    wait_for(control.isSteady, "steady after stopJ")
    assert receive.getActualQ()[0] < 1.4
    assert control.getAsyncOperationProgress() < 0


def test_speedj_runs_at_the_commanded_speed_until_speed_stop(control, receive):
    at_ready(control, receive)
    assert control.speedJ([0.2, 0, 0, 0, 0, -0.2], 1.0, 0.008)
    wait_for(lambda: np.allclose(receive.getActualQd(), [0.2, 0, 0, 0, 0, -0.2], atol=1e-9), "speedJ at speed")
    control.speedStop(2.0)
    wait_for(lambda: not any(receive.getActualQd()), "speedStop to rest")


def test_speedl_moves_the_tcp_at_the_commanded_velocity_until_stopl(control, receive):
    at_ready(control, receive)
    assert control.speedL([0.05, 0, -0.02, 0, 0, 0], 0.5, 0.008)
    wait_for(lambda: np.allclose(receive.getActualTCPSpeed(), [0.05, 0, -0.02, 0, 0, 0], atol=1e-4), "speedL at speed")
    control.stopL(1.0)
    wait_for(lambda: not any(receive.getActualQd()), "stopL to rest")


def test_servoj_and_servol_track_their_targets_until_servo_stop(control, receive):
    q = at_ready(control, receive)
    target = q + [0.05, -0.05, 0.05, 0, 0, 0.1]
    for _ in range(50):
        control.servoJ(target.tolist(), 0.5, 0.5, 0.008, 0.1, 300)
        time.sleep(0.008)
    wait_for(lambda: np.allclose(receive.getActualQ(), target, atol=1e-6), "servoJ at the target")
    pose = np.array(receive.getActualTCPPose()) + [0.0, 0.03, 0.02, 0, 0, 0]
    for _ in range(50):
        control.servoL(pose.tolist(), 0.5, 0.5, 0.008, 0.1, 300)
        time.sleep(0.008)
    wait_for(lambda: np.allclose(receive.getActualTCPPose(), pose, atol=1e-6), "servoL at the target")
    control.servoStop(2.0)
    assert control.moveJ(READY_Q)   # a non-RT command after the RT ones waits for ready, as on the robot


def test_kinematics_queries_agree_with_the_model(control, receive):
    q = at_ready(control, receive)
    assert np.allclose(control.getForwardKinematics(), forward_kinematics(q), atol=1e-12)
    other_q, tcp = [0.1, -1.8, 1.7, -1.5, -1.6, 0.2], [0, 0, 0.1, 0, 0, 0]
    # (getForwardKinematics(q) alone sends only q for command 44, whose script reads the TCP from
    # input_double_register_6..11: it gets whatever they last held, so it is not compared here.)
    assert np.allclose(control.getForwardKinematics(other_q, tcp), forward_kinematics(other_q, tcp), atol=1e-12)
    pose = np.array(receive.getActualTCPPose()) + [0.05, 0.02, -0.03, 0, 0, 0]
    solution = control.getInverseKinematics(pose.tolist())
    assert np.allclose(forward_kinematics(solution), pose, atol=1e-9)
    assert np.abs(np.array(solution) - q).max() < 0.5         # the branch nearest the current joints
    assert control.getInverseKinematicsHasSolution(pose.tolist())
    assert not control.getInverseKinematicsHasSolution([2.0, 0, 0.3, 0, math.pi, 0])
    assert control.isJointsWithinSafetyLimits(READY_Q) and not control.isJointsWithinSafetyLimits([7.0] * 6)
    # getStepTime reads the shared result register at once; the script fills it while the command stays.
    wait_for(lambda: control.getStepTime() == pytest.approx(0.002), "the step time")


def test_tcp_offset_and_payload(control, receive):
    q = np.array(receive.getActualQ())
    assert control.setTcp([0, 0, 0.1, 0, 0, 0])
    assert control.getTCPOffset() == pytest.approx([0, 0, 0.1, 0, 0, 0])
    wait_for(lambda: np.allclose(receive.getActualTCPPose(), forward_kinematics(q, [0, 0, 0.1, 0, 0, 0])), "new TCP")
    assert control.setTcp([0] * 6)
    assert control.setPayload(1.5, [0, 0, 0.05])
    wait_for(lambda: receive.getPayload() == 1.5, "the payload")


def test_digital_and_tool_outputs_and_tool_inputs(emulator, io, receive):
    assert io.setStandardDigitalOut(3, True) and io.setToolDigitalOut(1, True)
    wait_for(lambda: receive.getDigitalOutState(3) and receive.getDigitalOutState(17), "the outputs set")
    assert emulator.call("state_dict")["tool_outputs"] == [False, True]
    assert io.setToolDigitalOut(1, False) and io.setStandardDigitalOut(3, False)
    wait_for(lambda: not receive.getDigitalOutState(17) and not receive.getDigitalOutState(3), "the outputs cleared")
    emulator.call("set_tool_digital_input", 0, True)
    wait_for(lambda: receive.getDigitalInState(16), "tool input 0")
    emulator.call("set_tool_digital_input", 0, False)
    assert io.setSpeedSlider(0.5)
    wait_for(lambda: receive.getTargetSpeedFraction() == 0.5, "the speed slider")
    assert io.setSpeedSlider(1.0)


def test_custom_script_function_runs_and_the_control_script_comes_back(control, receive, io):
    """sendCustomScriptFunction: stop the control script, run a `def` program that signals done, re-upload."""
    assert control.sendCustomScriptFunction("VACUUM_ON", "set_tool_digital_out(0, True)\nsleep(0.05)")
    wait_for(lambda: receive.getDigitalOutState(16), "the custom program's output")
    wait_for(control.isProgramRunning, "the control script back")
    assert control.moveJ(READY_Q)
    assert io.setToolDigitalOut(0, False)


def test_a_second_control_client_gets_in_use(control):
    with pytest.raises(RuntimeError, match="in use"):
        rtde_control.RTDEControlInterface(HOST)
    assert control.isProgramRunning() and control.moveJ(READY_Q)


def test_out_of_reach_target_protective_stops_then_unlock_and_move_again(control, receive, dashboard):
    at_ready(control, receive)
    assert not control.moveL([1.5, 0.3, 0.4, 0, math.pi, 0], 0.25, 1.2)
    # moveL returns as the script ends; the receive stream shows the stop from its next packet on
    wait_for(lambda: receive.isProtectiveStopped(), "the protective stop in the RTDE stream")
    assert receive.getSafetyMode() == 3
    assert dashboard.safetystatus() == "Safetystatus: PROTECTIVE_STOP" and not control.isProgramRunning()
    assert not control.moveJ(READY_Q)
    wait_for(lambda: _unlock(dashboard), "the unlock to be accepted")
    wait_for(lambda: not receive.isProtectiveStopped(), "safety NORMAL")
    dashboard.closePopup()
    assert reupload(control)
    assert control.moveJ([0.2] + READY_Q[1:])


def reupload(control) -> bool:
    """reuploadScript returns once the script is sent; the program starts a moment later, as on a robot."""
    assert control.reuploadScript()
    return wait_for(control.isProgramRunning, "the control script to run")


def _unlock(dashboard) -> bool:
    """PolyScope refuses an unlock in the first seconds after the stop (the emulator: 0.3 s here)."""
    try:
        dashboard.unlockProtectiveStop()
        return True
    except Exception:
        return False


def test_injected_collision_stops_a_move(emulator, control, receive, dashboard):
    at_ready(control, receive)
    assert control.moveJ([1.5] + READY_Q[1:], 0.5, 1.0, True)
    wait_for(lambda: abs(receive.getActualQd()[0]) > 0.1, "the move to run")
    emulator.call("protective_stop", "collision")
    wait_for(receive.isProtectiveStopped, "the protective stop")
    assert not any(receive.getActualQd()) and receive.getActualQ()[0] < 1.5
    wait_for(lambda: _unlock(dashboard), "the unlock")
    assert reupload(control) and control.moveJ(READY_Q)


def test_emergency_stop_cuts_power_until_powered_on_again(emulator, control, receive, dashboard):
    emulator.call("emergency_stop", True)
    wait_for(receive.isEmergencyStopped, "the e-stop")
    assert receive.getRobotMode() == 3 and not control.moveJ(READY_Q)
    emulator.call("emergency_stop", False)
    wait_for(lambda: not receive.isEmergencyStopped(), "the e-stop released")
    dashboard.closeSafetyPopup()
    dashboard.powerOn()
    dashboard.brakeRelease()
    wait_for(lambda: receive.getRobotMode() == 7, "RUNNING again")
    assert reupload(control) and control.moveJ(READY_Q)


def test_disconnect_mid_move_stops_the_arm_and_a_new_client_takes_over(control, receive):
    at_ready(control, receive)
    assert control.moveJ([2.0] + READY_Q[1:], 0.5, 1.0, True)
    wait_for(lambda: abs(receive.getActualQd()[0]) > 0.1, "the move to run")
    control.disconnect()
    wait_for(lambda: not any(receive.getActualQd()), "the arm to stop")
    assert receive.getActualQ()[0] < 1.9 and receive.getRuntimeState() == 2   # the program still runs
    assert control.reconnect() and control.isProgramRunning()
    assert control.moveJ(READY_Q)
    receive.disconnect()
    assert receive.reconnect()
    wait_for(lambda: np.allclose(receive.getActualQ(), READY_Q), "fresh state after reconnect")


def test_dashboard_programs_and_queries(control, dashboard, receive):
    assert dashboard.polyscopeVersion() == "5.15.0.12345" and dashboard.getSerialNumber() == "20205500001"
    assert dashboard.getRobotModel() == "UR5"
    with pytest.raises(Exception):
        dashboard.loadURP("/programs/missing.urp")
    dashboard.loadURP("/programs/default.urp")
    assert dashboard.getLoadedProgram() == "Loaded program: /programs/default.urp"
    dashboard.play()
    assert dashboard.running() and dashboard.programState().startswith("PLAYING")
    dashboard.pause()
    assert dashboard.programState().startswith("PAUSED")
    wait_for(lambda: receive.getRuntimeState() == 4, "PAUSED")
    dashboard.stop()
    wait_for(lambda: receive.getRuntimeState() == 1, "STOPPED")
    assert not dashboard.running()
    assert reupload(control) and control.moveJ(READY_Q)


def test_dashboard_power_off(control, dashboard, receive):
    dashboard.powerOff()
    wait_for(lambda: receive.getRobotMode() == 3, "POWER_OFF")
    # The control interface reads the program's state from an RTDE stream of its own, which may be a
    # cycle behind the receive interface's.
    wait_for(lambda: not control.isProgramRunning(), "the control script ended by the power off")
    dashboard.brakeRelease()   # from POWER_OFF this powers on first, as on PolyScope
    wait_for(lambda: receive.getRobotMode() == 7, "RUNNING")
    assert reupload(control) and control.moveJ(READY_Q)


# ---------------------------------------------------------------------------------------------------
# Bad input: each case gets the controller's kind of answer (or a close for that client only), and
# a fresh ur_rtde client still works afterwards while the module's clients keep being served.

def rtde_packet(packet_type: str, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), ord(packet_type)) + payload


def read_packet(sock) -> tuple[int, bytes]:
    header = _read_exactly(sock, 3)
    size, packet_type = struct.unpack(">HB", header)
    return packet_type, _read_exactly(sock, size - 3)


def _read_exactly(sock, count: int) -> bytes:
    data = b""
    while len(data) < count:
        chunk = sock.recv(count - len(data))
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data


def closed_by_peer(sock) -> bool:
    sock.settimeout(TIMEOUT_S)
    try:
        while sock.recv(65536):
            pass
        return True
    except ConnectionResetError:
        return True


def still_served(receive) -> None:
    """The module's streaming client keeps getting data and a new client connects."""
    first = receive.getTimestamp()
    wait_for(lambda: receive.getTimestamp() > first, "the stream to go on")
    fresh = rtde_receive.RTDEReceiveInterface(HOST)
    assert fresh.getRobotMode() == receive.getRobotMode()
    fresh.disconnect()


def test_rtde_protocol_answers(receive):
    with socket.create_connection((HOST, 30004), timeout=TIMEOUT_S) as sock:
        sock.sendall(rtde_packet("V", struct.pack(">H", 1)))
        assert read_packet(sock) == (ord("V"), b"\x00")     # protocol 1 refused
        sock.sendall(rtde_packet("V", b"\x00"))              # wrong size
        assert read_packet(sock) == (ord("V"), b"\x00")
        sock.sendall(rtde_packet("V", struct.pack(">H", 2)))
        assert read_packet(sock) == (ord("V"), b"\x01")
        sock.sendall(rtde_packet("O", struct.pack(">d", 125.0) + b"timestamp,no_such_variable"))
        assert read_packet(sock) == (ord("O"), b"\x00DOUBLE,NOT_FOUND")
        sock.sendall(rtde_packet("O", struct.pack(">d", 5000.0) + b"timestamp"))
        assert read_packet(sock)[1][:1] == b"\x00"              # above 500 Hz
        sock.sendall(rtde_packet("I", b"no_such_input,"))
        assert read_packet(sock) == (ord("I"), b"\x00NOT_FOUND")
        sock.sendall(rtde_packet("I", b"input_double_register_30,"))
        assert read_packet(sock) == (ord("I"), b"\x02DOUBLE")       # the 2nd input request of this connection
        sock.sendall(rtde_packet("U", b"\x02" + b"\x01\x02"))        # truncated DATA: ignored, connection kept
        sock.sendall(rtde_packet("U", b"\x09" + bytes(8)))          # unknown recipe
        sock.sendall(rtde_packet("Z", b"garbage"))                   # unknown type
        sock.sendall(rtde_packet("S"))
        assert read_packet(sock) == (ord("S"), b"\x00")            # no valid output recipe: not started
        sock.sendall(rtde_packet("P"))
        assert read_packet(sock) == (ord("P"), b"\x01")
    still_served(receive)


def test_rtde_input_registers_owned_by_another_client_are_in_use(control):
    with socket.create_connection((HOST, 30004), timeout=TIMEOUT_S) as sock:
        sock.sendall(rtde_packet("V", struct.pack(">H", 2)))
        read_packet(sock)
        sock.sendall(rtde_packet("I", b"input_int_register_0,input_double_register_0,"))
        assert read_packet(sock) == (ord("I"), b"\x00IN_USE,IN_USE")


def test_rtde_framing_errors_close_only_that_client(receive):
    for garbage in (b"\x00\x01\x56", b"\xff\xff\x55" + bytes(100), bytes(range(256)) * 4):
        with socket.create_connection((HOST, 30004), timeout=TIMEOUT_S) as sock:
            sock.sendall(garbage)
            assert closed_by_peer(sock)
    still_served(receive)


def test_rtde_flood_of_requests_and_oversized_data(receive, control):
    with socket.create_connection((HOST, 30004), timeout=TIMEOUT_S) as sock:
        sock.sendall(rtde_packet("V", struct.pack(">H", 2)) * 20000)   # 100 kB of requests at once
        replies = 0
        while replies < 20000:
            packet_type, payload = read_packet(sock)
            assert (packet_type, payload) == (ord("V"), b"\x01")
            replies += 1
    with socket.create_connection((HOST, 30004), timeout=TIMEOUT_S) as sock:
        sock.sendall(rtde_packet("V", struct.pack(">H", 2)))
        read_packet(sock)
        sock.sendall(rtde_packet("I", b"input_double_register_31,"))
        assert read_packet(sock) == (ord("I"), b"\x01DOUBLE")
        sock.sendall(rtde_packet("U", b"\x01" + bytes(4000)))        # longer than its recipe: prefix applied
        sock.sendall(rtde_packet("V", struct.pack(">H", 2)))
        assert read_packet(sock) == (ord("V"), b"\x01")
    still_served(receive)
    assert control.moveJ(READY_Q)


def test_dashboard_garbage_and_floods(dashboard):
    with socket.create_connection((HOST, 29999), timeout=TIMEOUT_S) as sock:
        stream = sock.makefile("rb")
        assert stream.readline() == b"Connected: Universal Robots Dashboard Server\n"
        sock.sendall(b"\xff\xfe\x00garbage\n")
        assert stream.readline().startswith(b"could not understand: '")
        sock.sendall(b"robotmode\n" * 2000)
        assert all(stream.readline() == b"Robotmode: RUNNING\n" for _ in range(2000))
    with socket.create_connection((HOST, 29999), timeout=TIMEOUT_S) as sock:
        sock.recv(100)
        try:
            sock.sendall(b"x" * 100_000)        # a line without end: the server hangs up on this client
        except (BrokenPipeError, ConnectionResetError):
            pass
        assert closed_by_peer(sock)
    assert dashboard.robotmode() == "Robotmode: RUNNING"
    fresh = dashboard_client.DashboardClient(HOST)
    fresh.connect()
    assert fresh.safetystatus() == "Safetystatus: NORMAL"
    fresh.disconnect()


def test_script_ports_survive_garbage_and_floods(control, receive, io):
    for port in (30001, 30002, 30003):
        with socket.create_connection((HOST, port), timeout=TIMEOUT_S) as sock:
            sock.sendall(bytes(range(256)) * 64 + b"\nnot_a_function(((\n")
    with socket.create_connection((HOST, 30002), timeout=TIMEOUT_S) as sock:
        try:
            sock.sendall(b"def flood():\n" + b"  textmsg(1)\n" * 200_000)   # a program that never ends
        except (BrokenPipeError, ConnectionResetError):
            pass
        assert closed_by_peer(sock)
    with socket.create_connection((HOST, 30001), timeout=TIMEOUT_S) as sock:
        sock.sendall(b"set_tool_digital_out(0, True)\n")           # a single statement runs at once
    wait_for(lambda: receive.getDigitalOutState(16), "the statement's output")
    assert io.setToolDigitalOut(0, False)
    assert control.isProgramRunning() and control.moveJ(READY_Q)
