"""The host's driver of a UR5e arm, on the ur_rtde client (RTDE receive/control/IO and the dashboard server).

It talks to a real controller or the emulated one the same way. Joints in rad, poses [x, y, z, rx, ry, rz]
in m and rad (rotation vector), in the arm base frame.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import dashboard_client
import rtde_control
import rtde_io
import rtde_receive

from floorloop.host.drivers.errors import ConnectionLost, DeviceError, Fault, Refused, Timeout

ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT"}
ROBOT_MODE_RUNNING = 7
RUNTIME_PLAYING = 2
TOOL_OUTPUT_BITS = (16, 17)
# PolyScope refuses to unlock a protective stop in its first 5 s; retry for a little longer than that.
UNLOCK_RETRY_S = 8.0
STATE_CATCH_UP_S = 0.5  # how long a failed command waits for the state stream to say why
MOVE_POLL_S = 0.02  # an interruptible move's watch: 10 mm at 0.5 m/s
AT_REST_RAD_S = 1e-3

log = logging.getLogger(__name__)


class UrDriverError(DeviceError):
    """Base of the driver's errors."""


class UrConnectionError(UrDriverError, ConnectionLost):
    """The controller cannot be reached, or the link dropped and could not be re-established."""


class UrCommandError(UrDriverError, Refused):
    """The controller did not carry out a command (program not running, robot not powered...)."""


class UrTimeout(UrDriverError, Timeout):
    """The arm did not reach the awaited mode (powered, running, stop cleared) in time."""


class UrSafetyStop(UrDriverError, Fault):
    """A protective or emergency stop ended the command; clear_errors() recovers from a protective stop."""


@dataclass(frozen=True)
class UrStatus:
    robot_mode: str
    safety_mode: str
    program_running: bool
    protective_stopped: bool
    emergency_stopped: bool
    joints_rad: tuple[float, ...]
    joint_speeds_rad_s: tuple[float, ...]
    tcp_pose: tuple[float, ...]
    tool_outputs: tuple[bool, bool]
    tool_inputs: tuple[bool, bool]
    digital_outputs: int
    speed_scaling: float
    controller_time_s: float

    @property
    def ready(self) -> bool:
        """Powered, brakes released, safety normal and the control script running: moves will be accepted."""
        return self.robot_mode == "RUNNING" and self.safety_mode == "NORMAL" and self.program_running


class UrDriver:
    """One UR controller. connect() first; every call raises a UrDriverError subclass on failure."""

    def __init__(self, host: str, ready_timeout_s: float = 30.0):
        self.host = host
        self.ready_timeout_s = ready_timeout_s
        self.receive: rtde_receive.RTDEReceiveInterface | None = None
        self.control: rtde_control.RTDEControlInterface | None = None
        self.io: rtde_io.RTDEIOInterface | None = None
        self.dashboard: dashboard_client.DashboardClient | None = None

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        """Dashboard and RTDE receive. The control interface follows on the first motion command once
        the arm is RUNNING (its constructor uploads the control script, which the controller only runs
        then), the IO interface on the first output set: both own RTDE input registers, which only one
        client at a time may, so a driver that only reads leaves them free."""
        try:
            self.dashboard = dashboard_client.DashboardClient(self.host)
            self.dashboard.connect()
            self.receive = rtde_receive.RTDEReceiveInterface(self.host)
        except RuntimeError as error:
            self.close()
            raise UrConnectionError(f"cannot connect to the UR controller at {self.host}: {error}") from error
        log.info("UR controller %s connected (dashboard, RTDE receive)", self.host)

    def _connect_control(self) -> None:
        try:
            if self.control is None:
                self.control = rtde_control.RTDEControlInterface(self.host)
                log.info("UR controller %s: RTDE control connected, control script uploaded", self.host)
            elif not self.control.isConnected():
                log.warning("UR controller %s: RTDE control lost, reconnecting", self.host)
                self.control.reconnect()
        except RuntimeError as error:
            self.control = None
            raise UrCommandError(f"the control script does not start on {self.host}: {error}") from error

    def reconnect(self) -> None:
        """After the controller or the link dropped: new connections on every interface."""
        self.close()
        self.connect()

    def close(self) -> None:
        for client in (self.control, self.io, self.receive):
            if client is not None:
                try:
                    client.disconnect()
                except RuntimeError:
                    pass
        if self.dashboard is not None:
            try:
                self.dashboard.disconnect()
            except RuntimeError:
                pass
        self.control = self.io = self.receive = self.dashboard = None

    def __enter__(self) -> "UrDriver":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _live_receive(self) -> rtde_receive.RTDEReceiveInterface:
        """The receive interface, reconnected if its stream broke (controller restart, cable)."""
        if self.receive is None:
            raise UrConnectionError("not connected: call connect() first")
        if not self.receive.isConnected():
            log.warning("UR controller %s: RTDE receive lost, reconnecting", self.host)
            try:
                self.reconnect()
            except UrDriverError as error:
                raise UrConnectionError(f"lost the UR controller at {self.host}: {error}") from error
        return self.receive

    def _dashboard(self, command) -> str:
        if self.dashboard is None:
            raise UrConnectionError("not connected: call connect() first")
        try:
            if not self.dashboard.isConnected():
                self.dashboard.connect()
            return command(self.dashboard)
        except RuntimeError as error:
            if self.dashboard.isConnected():
                raise UrCommandError(f"dashboard server at {self.host} refused: {error}") from error
            raise UrConnectionError(f"dashboard server at {self.host}: {error}") from error

    # ------------------------------------------------------------------ status
    def status(self) -> UrStatus:
        receive = self._live_receive()
        outputs = receive.getActualDigitalOutputBits()
        inputs = receive.getActualDigitalInputBits()
        return UrStatus(
            robot_mode=ROBOT_MODES.get(receive.getRobotMode(), str(receive.getRobotMode())),
            safety_mode=SAFETY_MODES.get(receive.getSafetyMode(), str(receive.getSafetyMode())),
            program_running=receive.getRuntimeState() == RUNTIME_PLAYING,
            protective_stopped=receive.isProtectiveStopped(), emergency_stopped=receive.isEmergencyStopped(),
            joints_rad=tuple(receive.getActualQ()), joint_speeds_rad_s=tuple(receive.getActualQd()),
            tcp_pose=tuple(receive.getActualTCPPose()),
            tool_outputs=tuple(bool(outputs >> bit & 1) for bit in TOOL_OUTPUT_BITS),
            tool_inputs=tuple(bool(inputs >> bit & 1) for bit in TOOL_OUTPUT_BITS),
            digital_outputs=outputs, speed_scaling=receive.getSpeedScaling(), controller_time_s=receive.getTimestamp())

    def _wait_for(self, condition, what: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition(self.status()):
                return
            time.sleep(0.02)
        raise UrTimeout(f"timed out after {timeout_s} s waiting for {what} (now {self.status()})")

    # ------------------------------------------------------------------ power
    def power_on(self) -> UrStatus:
        """Power on and release the brakes, then start the control script; returns once moves are accepted."""
        status = self.status()
        if status.emergency_stopped:
            raise UrSafetyStop("the emergency stop is pressed")
        if status.robot_mode != "RUNNING":
            log.info("UR controller %s: powering on from %s", self.host, status.robot_mode)
            self._dashboard(lambda d: d.powerOn())
            self._wait_for(lambda s: s.robot_mode in ("IDLE", "RUNNING"), "IDLE after power on", self.ready_timeout_s)
            self._dashboard(lambda d: d.brakeRelease())
            self._wait_for(lambda s: s.robot_mode == "RUNNING", "RUNNING after brake release", self.ready_timeout_s)
        self._ensure_program()
        return self.status()

    def power_off(self) -> None:
        self._dashboard(lambda d: d.powerOff())
        self._wait_for(lambda s: s.robot_mode == "POWER_OFF", "POWER_OFF", self.ready_timeout_s)

    def _ensure_program(self) -> None:
        """The control script runs (uploaded again if a stop or another program ended it)."""
        self._connect_control()
        if not self.control.isProgramRunning():
            if not self.control.reuploadScript():
                raise UrCommandError("the controller refused the control script")
            self._wait_for(lambda s: s.program_running, "the control script to run", self.ready_timeout_s)

    # ------------------------------------------------------------------ motion and IO
    def move_joints(self, joints_rad, speed_rad_s: float = 1.05, acceleration_rad_s2: float = 1.4,
                    until: Callable[[], bool] | None = None) -> bool:
        """moveJ; until as for move_linear (stopJ)."""
        joints = [float(q) for q in joints_rad]
        return self._move("moveJ", lambda c, asynchronous: c.moveJ(joints, speed_rad_s, acceleration_rad_s2, asynchronous),
                          until, lambda c: c.stopJ(acceleration_rad_s2))

    def move_linear(self, pose, speed_m_s: float = 0.25, acceleration_m_s2: float = 1.2,
                    until: Callable[[], bool] | None = None) -> bool:
        """moveL; with until, asynchronous and stopped (stopL, to rest) once until() is true: False then,
        True when the move reached its target."""
        target = [float(v) for v in pose]
        return self._move("moveL", lambda c, asynchronous: c.moveL(target, speed_m_s, acceleration_m_s2, asynchronous),
                          until, lambda c: c.stopL(acceleration_m_s2))

    def move_joints_to_pose(self, pose, speed_rad_s: float = 1.05, acceleration_rad_s2: float = 1.4,
                            until: Callable[[], bool] | None = None) -> bool:
        """moveJ to a TCP pose (ur_rtde's moveJ_IK): the controller's inverse kinematics picks the joints
        nearest the current ones and the joints move in joint space, so no singularity lies on the way.
        until as for move_linear (stopJ)."""
        target = [float(v) for v in pose]
        return self._move("moveJ_IK",
                          lambda c, asynchronous: c.moveJ_IK(target, speed_rad_s, acceleration_rad_s2, asynchronous),
                          until, lambda c: c.stopJ(acceleration_rad_s2))

    def _move(self, name: str, start, until: Callable[[], bool] | None, stop) -> bool:
        """start(control, asynchronous): blocking without until; with it, an asynchronous move watched
        every MOVE_POLL_S: True when it ends on its target, False when until() stopped it (decelerated
        to rest). A safety stop or an ended script raise either way."""
        if until is None:
            self._checked_command(name, lambda c: start(c, False))
            return True

        def operation():
            return self._command("getAsyncOperationProgressEx", lambda c: c.getAsyncOperationProgressEx())

        before = operation().operationId()
        self._checked_command(name, lambda c: start(c, True))  # accepted at once; the move runs on
        while True:
            now = operation()  # done: this move's operation (a new id) no longer runs
            done = now.operationId() != before and not now.isAsyncOperationRunning()
            self._raise_if_stopped(name, self.status())
            if done:
                return True
            if until():
                self._command("stop", stop)
                self._wait_for(lambda s: max(map(abs, s.joint_speeds_rad_s)) < AT_REST_RAD_S, "the arm at rest",
                               self.ready_timeout_s)
                return False
            time.sleep(MOVE_POLL_S)

    def stop(self, deceleration_rad_s2: float = 2.0) -> None:
        """Decelerates any motion to rest (the control script keeps running)."""
        if self.control is None and self._live_receive().getRobotMode() != ROBOT_MODE_RUNNING:
            return     # not powered: nothing moves
        self._command("stopJ", lambda c: c.stopJ(deceleration_rad_s2))

    def set_tool_output(self, index: int, value: bool) -> None:
        if index not in (0, 1):
            raise ValueError(f"the UR tool has digital outputs 0 and 1, not {index}")
        self._io("setToolDigitalOut", lambda io: io.setToolDigitalOut(index, bool(value)))

    def set_digital_output(self, index: int, value: bool) -> None:
        if not 0 <= index <= 7:
            raise ValueError(f"standard digital outputs are 0-7, not {index}")
        self._io("setStandardDigitalOut", lambda io: io.setStandardDigitalOut(index, bool(value)))

    def _io(self, name: str, call) -> None:
        self._live_receive()
        try:
            if self.io is None:
                self.io = rtde_io.RTDEIOInterface(self.host)
            if not call(self.io):
                raise UrCommandError(f"{name} was not sent")
        except RuntimeError as error:
            raise UrConnectionError(f"{name}: {error}") from error

    def _command(self, name: str, call):
        if self.control is None:
            if self._live_receive().getRobotMode() != ROBOT_MODE_RUNNING:
                raise UrCommandError(f"{name}: the robot is not ready (power it on first)")
            self._connect_control()
        try:
            return call(self.control)
        except RuntimeError as error:
            raise UrConnectionError(f"{name}: {error}") from error

    def _checked_command(self, name: str, call) -> None:
        """Runs a blocking control command and explains a False answer from the controller's state."""
        if self._command(name, call):
            return
        # The command's answer can overtake the RTDE sample that shows why it failed: give the
        # state stream a moment to catch up before explaining.
        deadline = time.monotonic() + STATE_CATCH_UP_S
        status = self.status()
        while (not (status.emergency_stopped or status.protective_stopped or not status.program_running)
               and time.monotonic() < deadline):
            time.sleep(0.01)
            status = self.status()
        self._raise_if_stopped(name, status)
        raise UrCommandError(f"{name} failed")

    def _raise_if_stopped(self, name: str, status: UrStatus) -> None:
        if status.emergency_stopped or status.protective_stopped:
            stop = ("emergency stop" if status.emergency_stopped
                    else "protective stop (target out of reach, a limit, or a collision)")
            log.info("UR controller %s: %s ended %s", self.host, stop, name)
            raise UrSafetyStop(f"{name}: {stop}")
        if not status.program_running:
            raise UrCommandError(f"{name}: the control script is not running (robot {status.robot_mode})")

    # ------------------------------------------------------------------ recovery
    def clear_errors(self) -> UrStatus:
        """Unlocks a protective stop (retrying through PolyScope's 5 s rule), closes popups and restarts
        the control script; powers on again after an e-stop was released."""
        status = self.status()
        if status.emergency_stopped:
            raise UrSafetyStop("the emergency stop is still pressed: release it first")
        if status.protective_stopped:
            # The 5 s are the controller's (its clock is the state stream's timestamp); the wall-clock bound
            # is for a controller whose clock stands still.
            deadline_s, wall_deadline = status.controller_time_s + UNLOCK_RETRY_S, time.monotonic() + 4 * UNLOCK_RETRY_S
            while True:
                try:
                    self._dashboard(lambda d: d.unlockProtectiveStop())
                    break
                except UrCommandError:
                    if self.status().controller_time_s > deadline_s or time.monotonic() > wall_deadline:
                        raise
                    time.sleep(0.2)
            self._wait_for(lambda s: not s.protective_stopped, "the protective stop to clear", self.ready_timeout_s)
            log.info("UR controller %s: protective stop unlocked", self.host)
        self._dashboard(lambda d: d.closeSafetyPopup())
        self._dashboard(lambda d: d.closePopup())
        return self.power_on()
