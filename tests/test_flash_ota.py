"""OTA updates (ArduinoOTA's espota protocol) of emulated robots: one robot, a wrong password, a
driving robot (no update while the wheels turn), a robot that does not come back (the rollout stops
at it; at the canary, before any other robot is touched), and the six robots of the reference cell
flashed (canary, then three at a time) and then driven."""
import threading
import time

import pytest
from waiting import wait_for

from floorloop.cells.description import load_cell
from floorloop.host.drivers.robot import RobotDriver
from floorloop.protocol.firmware_image import make_image
from floorloop.sim_bridge.emulated_secrets import sim_robot_key
from floorloop.sim_bridge.robots.world import World
from floorloop.sim_bridge.runner import SimRunner
from floorloop.tools import ota
from floorloop.tools.flash import main as flash_main
from floorloop.tools.ota import OtaError, OtaTarget, rollout, update

SIX = load_cell("cells/reference_six.toml")
IMAGE = make_image((0, 4, 2), 120_000, label="ota-test")


@pytest.fixture
def six_robots(tmp_path):
    world = World(SIX, ports="any", flash_dir=str(tmp_path))
    runner = SimRunner(world, "ota", clock="realtime")
    runner.start()
    yield world, runner
    runner.stop()
    world.close()


def target(world: World, robot_id: int, key: bytes | None = None) -> OtaTarget:
    robot = world.robots[robot_id]
    return OtaTarget(robot_id, robot.ota.address, robot.link.address, key or sim_robot_key(SIX, robot_id))


def test_one_robot_is_updated_and_comes_back_with_the_new_version(six_robots):
    world, _ = six_robots
    boots_before = world.robots[2].firmware.storage()
    update(target(world, 2), IMAGE, (0, 4, 2), timeout_s=30.0)
    assert world.robots[2].flash.chip.read(0, len(IMAGE)) == IMAGE
    assert world.robots[2].firmware.storage()[:8] == boots_before[:8]  # its config survived


def test_a_wrong_password_is_refused_and_reported(six_robots):
    world, _ = six_robots
    with pytest.raises(OtaError, match="robot 4 refused the OTA password"):
        update(target(world, 4, key=bytes(32)), IMAGE, (0, 4, 2), timeout_s=10.0)
    assert world.robots[4].ota.refused == 1


def test_a_robot_driving_checks_the_password_but_runs_no_update(six_robots, monkeypatch):
    """As the core's ArduinoOTA does on the board: the invitation and the password are answered at once
    (a wrong one refused), the update waits for handle(), which the board skips while the wheels turn;
    the host gives up and says why. Once the robot stands, the stale update fails to connect back and
    leaves the flash as it was; the next update goes through."""
    world, _ = six_robots
    monkeypatch.setattr(ota, "INVITATION_TIMEOUT_S", 1.5)
    done = threading.Event()

    def drive():
        with RobotDriver.over_udp(0, sim_robot_key(SIX, 0), world.robots[0].link.address) as driver:
            driver.connect()
            while not done.is_set():
                driver.set_twist(0.1, 0.0)
                driver.poll()
                time.sleep(0.05)

    driving = threading.Thread(target=drive)
    driving.start()
    try:
        time.sleep(1.0)
        assert world.robots[0].ota_silent()  # its wheels turn
        with pytest.raises(OtaError, match="robot 0 refused the OTA password"):
            update(target(world, 0, key=bytes(32)), IMAGE, (0, 4, 2), timeout_s=10.0)
        with pytest.raises(OtaError, match="did not answer the OTA authentication .*OTA is refused while the wheels"):
            update(target(world, 0), IMAGE, (0, 4, 2), timeout_s=10.0)
        assert world.robots[0].ota.state == "run update"  # authenticated, waiting for the wheels to stand
    finally:
        done.set()
        driving.join()
    wait_for(lambda: world.robots[0].ota.state == "idle", "the stale update to run and fail", timeout_s=20.0)
    assert world.robots[0].flash.chip.read(0, len(IMAGE)) != IMAGE
    update(target(world, 0), IMAGE, (0, 4, 2), timeout_s=30.0)
    assert world.robots[0].flash.chip.read(0, len(IMAGE)) == IMAGE


def test_the_rollout_stops_at_a_robot_that_does_not_come_back(six_robots):
    world, runner = six_robots
    with runner.lock:
        world.inject_fault({"kind": "ota_brick", "robot_id": 3})
    with pytest.raises(OtaError, match=r"rollout stopped: robot 3 did not come back with 0.4.2 within 8 s") as stop:
        rollout([target(world, i) for i in (0, 3, 5)], IMAGE, (0, 4, 2), parallel=1, timeout_s=8.0)
    assert "(updated: [0])" in str(stop.value)
    assert world.robots[0].flash.chip.read(0, len(IMAGE)) == IMAGE
    assert world.robots[5].flash.chip.read(0, len(IMAGE)) != IMAGE  # never started: the rollout had stopped


def test_a_canary_that_does_not_come_back_stops_the_rollout_before_the_others(six_robots):
    world, runner = six_robots
    with runner.lock:
        world.inject_fault({"kind": "ota_brick", "robot_id": 2})
    with pytest.raises(OtaError, match=r"rollout stopped at the canary: robot 2 did not come back .*\(updated: none\)"):
        rollout([target(world, i) for i in (2, 0, 1, 4)], IMAGE, (0, 4, 2), parallel=3, timeout_s=5.0)
    assert world.robots[2].flash.chip.read(0, len(IMAGE)) == IMAGE
    assert all(world.robots[i].flash.chip.read(0, len(IMAGE)) != IMAGE for i in (0, 1, 4))


def test_six_robots_are_flashed_over_the_air_and_then_driven(six_robots):
    world, _ = six_robots
    progress, sending, peak, reports, lock = {}, set(), [0], [], threading.Lock()

    def seen(rid: int, sent: int, total: int) -> None:  # from the rollout's threads
        with lock:
            progress[rid] = sent / total
            (sending.add if sent < total else sending.discard)(rid)
            peak[0] = max(peak[0], len(sending))
            reports.append((rid, sent == total))

    done = rollout([target(world, i) for i in range(6)], IMAGE, (0, 4, 2), parallel=3, timeout_s=30.0,
                   progress=seen)
    assert done == list(range(6)) and sorted(progress) == list(range(6))
    assert all(share == 1.0 for share in progress.values())
    canary_done = reports.index((0, True))
    assert all(rid == 0 for rid, _ in reports[:canary_done])  # the canary first, alone
    print(f"transfers at once after the canary: at most {peak[0]} (bound 3)")
    assert peak[0] <= 3
    start = {rid: (r.body.pose.x_m, r.body.pose.y_m) for rid, r in world.robots.items()}
    drivers = [RobotDriver.over_udp(i, sim_robot_key(SIX, i), world.robots[i].link.address) for i in range(6)]
    try:
        for driver in drivers:
            assert (driver.connect().firmware_minor, driver.identity.firmware_patch) == (4, 2)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            for driver in drivers:
                driver.set_twist(0.1, 0.0)
                driver.poll()
            time.sleep(0.05)
    finally:
        for driver in drivers:
            driver.close()
    moved = {rid: abs(r.body.pose.x_m - start[rid][0]) for rid, r in world.robots.items()}
    print(f"OTA of six robots, then 1.5 s at 0.1 m/s: moved {moved}")
    assert all(distance > 0.03 for distance in moved.values())


def cell_at(world: World, path, keys: dict[int, bytes]) -> tuple[str, str]:
    """A copy of the six-robot cell file at the world's actual endpoints, and a secrets file."""
    text = open("cells/reference_six.toml").read()
    for rid, robot in world.robots.items():
        spec = SIX.robot(rid)
        text = text.replace(f'udp = "{spec.udp}"', 'udp = "%s:%d"' % robot.link.address)
        text = text.replace(f'ota = "{spec.ota}"', 'ota = "%s:%d"' % robot.ota.address)
    (path / "cell.toml").write_text(text)
    (path / "secrets.toml").write_text("".join(f'[robots.{i}]\nkey = "{key.hex()}"\n' for i, key in keys.items()))
    (path / "secrets.toml").chmod(0o600)
    return str(path / "cell.toml"), str(path / "secrets.toml")


def test_floorloop_flash_ota_from_the_cell_file(six_robots, tmp_path, capsys):
    world, _ = six_robots
    keys = {i: sim_robot_key(SIX, i) for i in range(6)}
    (tmp_path / "fw.bin").write_bytes(IMAGE)
    cell, secrets = cell_at(world, tmp_path, {**keys, 5: bytes(32)})  # robot 5's key is wrong
    assert flash_main(["--ota", "--cell", cell, "--secrets", secrets, "--image", str(tmp_path / "fw.bin"),
                       "--robots", "0,3,5", "--parallel", "2", "--timeout", "20"]) == 1
    captured = capsys.readouterr()
    assert "robot   0 [##############################] 100%" in captured.out
    assert "robot 5 refused the OTA password" in captured.err and "updated: [0, 3]" in captured.err
    cell, secrets = cell_at(world, tmp_path, keys)
    assert flash_main(["--ota", "--cell", cell, "--secrets", secrets, "--image", str(tmp_path / "fw.bin"),
                       "--robots", "5", "--timeout", "20"]) == 0
    assert "robots [5] run 0.4.2" in capsys.readouterr().out
