"""One vocabulary over every host driver: the same life cycle (connect, close, `with`), errors that
are all DeviceErrors of one kind, a driver that closes only what it opened, and `--log-level` on the
`floorloop` command."""
import inspect
import logging
import socket

import pytest

from floorloop.host.drivers import errors, gripper, mir, mir_modbus, robot, station, ur
from floorloop.protocol.transport import UdpTransport
from floorloop.tools import cli

DRIVERS = [robot.RobotDriver, ur.UrDriver, mir.MirClient, mir_modbus.MirModbus, gripper.RobotiqGripperDriver,
           station.ModbusStation, station.JobStationDriver, station.ChargerDriver]
KINDS = (errors.ConnectionLost, errors.Refused, errors.Timeout, errors.Fault, errors.WrongDevice)
DRIVER_MODULES = (robot, ur, mir, mir_modbus, gripper, station)


@pytest.mark.parametrize("driver", DRIVERS, ids=lambda d: d.__name__)
def test_every_driver_has_the_one_life_cycle(driver):
    for method in ("connect", "close", "__enter__", "__exit__"):
        assert callable(getattr(driver, method, None)), f"{driver.__name__} has no {method}()"
    assert list(inspect.signature(driver.close).parameters) == ["self"], "close() closes, and takes nothing"


def driver_errors():
    return [value for module in DRIVER_MODULES for value in vars(module).values()
            if inspect.isclass(value) and issubclass(value, BaseException) and value.__module__ == module.__name__]


def test_every_driver_error_is_a_device_error_of_one_kind():
    found = driver_errors()
    assert len(found) >= 25
    for error in found:
        assert issubclass(error, errors.DeviceError), error
        kinds = [kind for kind in KINDS if issubclass(error, kind)]
        device_base = error.__bases__ == (errors.DeviceError,)  # GripperError...: what is raised derives from it
        assert len(kinds) == (0 if device_base else 1), (error, kinds)


def test_a_caller_catches_one_kind_across_devices():
    assert issubclass(gripper.GripperTimeout, errors.Timeout) and issubclass(station.StationTimeout, errors.Timeout)
    assert issubclass(ur.UrConnectionError, errors.ConnectionLost) and issubclass(mir.MirConnectionError,
                                                                                  errors.ConnectionLost)
    assert issubclass(robot.RobotRefused, errors.Refused) and issubclass(station.StationRefused, errors.Refused)


def test_the_gripper_fingers_move_by_grip_and_release():
    assert callable(gripper.RobotiqGripperDriver.grip) and callable(gripper.RobotiqGripperDriver.release)
    assert not hasattr(gripper.RobotiqGripperDriver, "open") and not hasattr(gripper.RobotiqGripperDriver, "disconnect")


def test_the_robot_driver_closes_only_the_transport_it_opened():
    with UdpTransport(remote=("127.0.0.1", 9)) as given:
        robot.RobotDriver(1, bytes(32), given).close()
        assert given.sock.fileno() != -1  # still the caller's, still open
    own = robot.RobotDriver.over_udp(1, bytes(32), ("127.0.0.1", 9))
    own.close()
    assert own.transport.sock.fileno() == -1


def test_the_link_statistics_keep_only_the_newest_round_trips():
    """A driver runs for days: its RTT samples are a window of the newest, not a list that grows."""
    stats = robot.LinkStats()
    rtts_s = [i * 1e-4 for i in range(3 * robot.RTT_SAMPLES)]
    for rtt_s in rtts_s:
        stats.rtt_samples_s.append(rtt_s)
    newest = rtts_s[-robot.RTT_SAMPLES:]
    assert list(stats.rtt_samples_s) == newest
    assert stats.median_rtt_s == newest[len(newest) // 2]


@pytest.fixture
def restore_log_level():
    logger = logging.getLogger("floorloop")
    level = logger.level
    yield
    logger.setLevel(level)


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_log_level_debug_is_taken_and_logs(restore_log_level, caplog, capsys):
    assert cli.main(["--log-level", "debug", "station", f"127.0.0.1:{closed_port()}", "status"]) == 1
    assert "cannot connect" in capsys.readouterr().err
    records = [r for r in caplog.records if r.name.startswith("floorloop.host.drivers")]
    assert records and records[0].levelno == logging.DEBUG, caplog.records


def test_an_unknown_log_level_is_refused(restore_log_level, capsys):
    with pytest.raises(SystemExit):
        cli.main(["--log-level", "chatty", "station", "127.0.0.1:1", "status"])
    assert "invalid choice" in capsys.readouterr().err
