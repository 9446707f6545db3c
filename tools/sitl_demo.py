"""The firmware-in-the-loop demo: the SITL robot process (the real firmware core on simulated
motors) is provisioned over its serial console, driven over UDP, and left to its failsafe."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from floorloop.protocol.messages import SetTwist, Telemetry
from floorloop.protocol.tables import PARAMS, Fault, ParamId
from floorloop.tools import provision
from floorloop.tools.sitl_robot import SignedLink, running_sitl_robot

ROBOT_ID = 3
LINEAR_M_S = 0.2
ANGULAR_RAD_S = 0.5


def main(argv: list[str] | None = None) -> int:
    key = os.urandom(32)
    radius = PARAMS[ParamId.WHEEL_RADIUS_M].default
    half_base = PARAMS[ParamId.WHEELBASE_M].default / 2
    setpoint_left = (LINEAR_M_S - ANGULAR_RAD_S * half_base) / radius
    timeout_s = PARAMS[ParamId.FAILSAFE_TIMEOUT_S].default
    with tempfile.TemporaryDirectory() as scratch:
        secrets = Path(scratch) / "secrets.toml"
        secrets.write_text(f'[robots.{ROBOT_ID}]\nkey = "{key.hex()}"\n')
        secrets.chmod(0o600)
        with running_sitl_robot(Path(scratch) / "robot.cfg") as robot:
            print(f"SITL robot process: UDP {robot.udp[0]}:{robot.udp[1]}, console {robot.console}")
            if provision.main(["--port", robot.console, "--robot", str(ROBOT_ID), "--ssid", "demo-cell",
                               "--ip", "192.168.7.23", "--gateway", "192.168.7.1", "--secrets", str(secrets),
                               "--reboot"]) != 0:
                return 1
            link = SignedLink(robot.udp, ROBOT_ID, key)
            link.wait_alive()
            print(f"driving {LINEAR_M_S} m/s, {ANGULAR_RAD_S} rad/s for 2 s (left wheel setpoint "
                  f"{setpoint_left:.2f} rad/s), commands at 20 Hz:")
            latest = None
            for tick in range(40):
                link.send(SetTwist(linear_m_s=LINEAR_M_S, angular_rad_s=ANGULAR_RAD_S, lifetime_s=0.5))
                latest = next((m for m in reversed(list(link.messages(0.05))) if isinstance(m, Telemetry)), latest)
                if tick % 10 == 9 and latest:
                    print(f"  t {latest.uptime_s:6.2f} s  wheels {latest.measured_left_rad_s:6.2f} / "
                          f"{latest.measured_right_rad_s:6.2f} rad/s  duty {latest.duty_left:+.2f} / "
                          f"{latest.duty_right:+.2f}  pose ({latest.pose_x_m:.3f}, {latest.pose_y_m:.3f}) m "
                          f"{latest.heading_rad:+.2f} rad  battery {latest.battery_v:.2f} V")
            driving_ok = latest is not None and abs(latest.measured_left_rad_s - setpoint_left) < 0.05 * abs(setpoint_left)
            print("commands stop; the robot's failsafe takes over:")
            stopped = next((m for m in link.messages(1.5) if isinstance(m, Telemetry)
                            and m.duty_left == 0.0 and m.duty_right == 0.0), None)
            link.close()
    if stopped is None:
        print("demo FAILED: the motors never stopped")
        return 1
    print(f"  motors off {stopped.last_command_age_s:.3f} s after the last command (timeout {timeout_s} s, then a "
          f"controlled deceleration), faults {Fault(stopped.fault_flags)!r}")
    failsafe_ok = stopped.fault_flags & Fault.FAILSAFE_TIMEOUT and stopped.last_command_age_s < timeout_s + 0.3
    ok = bool(driving_ok and failsafe_ok)
    print("firmware-in-the-loop demo passed" if ok else "firmware-in-the-loop demo FAILED")
    return 0 if ok else 1
