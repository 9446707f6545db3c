"""The real esptool (PyPI, unmodified) against the emulated ESP8266 bootloader on a pty, and
`floorloop flash --port PTY --image` against a robot of the emulated cell put in bootloader mode:
write, verify, read the MAC and the flash size; a corrupted transfer, a baud rate the board's USB
bridge does not carry, a chip that does not answer, an image too big -> a clear error, and the
robot's config sector untouched."""
import subprocess
import sys

import pytest

from floorloop.cells.description import load_cell
from floorloop.protocol.firmware_image import make_image
from floorloop.sim_bridge.bootloader.flash_chip import FlashChip
from floorloop.sim_bridge.bootloader.serial_loader import SerialBootloader
from floorloop.sim_bridge.emulated_secrets import sim_robot_key
from floorloop.sim_bridge.fieldbus.ptys import Pty
from floorloop.sim_bridge.robots.world import World
from floorloop.sim_bridge.runner import SimRunner
from floorloop.tools.flash import main as flash_main
from floorloop.tools.ota import OtaTarget, wait_for_version

MAC = bytes.fromhex("18fe34a1b2c3")
CONFIG = b"\x05\x00robot"


@pytest.fixture
def chip(tmp_path, request):
    size = getattr(request, "param", 4 * 1024 * 1024)
    flash = FlashChip(tmp_path / "robot.flash", size)
    flash.program(flash.config_offset, CONFIG)
    pty = Pty()
    loader = SerialBootloader(flash, MAC)
    loader.enter(pty)
    yield loader, pty
    loader.stop()
    pty.close()
    flash.close()


def esptool(pty: Pty, *args: str, baud: int = 115200) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "esptool", "--chip", "esp8266", "--port", pty.path, "--baud", str(baud),
                           "--before", "no-reset", "--after", "no-reset", "--connect-attempts", "2", *args],
                          capture_output=True, text=True, timeout=180)


def config_untouched(flash: FlashChip) -> bool:
    return flash.read(flash.config_offset, len(CONFIG)) == CONFIG


def test_esptool_writes_verifies_and_reads_the_chip(chip, tmp_path):
    loader, pty = chip
    image = make_image((0, 2, 0), 60_000)
    (tmp_path / "fw.bin").write_bytes(image)
    written = esptool(pty, "write-flash", "0x0", str(tmp_path / "fw.bin"), baud=460800)
    assert written.returncode == 0, written.stdout + written.stderr
    assert "Hash of data verified" in written.stdout
    assert loader.loader.flash.read(0, len(image)) == image
    assert esptool(pty, "verify-flash", "0x0", str(tmp_path / "fw.bin")).returncode == 0
    mac = esptool(pty, "read-mac")
    assert "18:fe:34:a1:b2:c3" in mac.stdout
    assert "Detected flash size: 4MB" in esptool(pty, "flash-id").stdout
    assert config_untouched(loader.loader.flash)


def test_the_rom_loader_alone_writes_the_image(chip, tmp_path):
    """--no-stub: esptool talks to the ROM's own FLASH_BEGIN/DATA/END (uncompressed, 1 kB blocks)."""
    loader, pty = chip
    image = make_image((0, 2, 0), 20_000, seed=3)
    (tmp_path / "fw.bin").write_bytes(image)
    written = esptool(pty, "--no-stub", "write-flash", "0x0", str(tmp_path / "fw.bin"))
    assert written.returncode == 0, written.stdout + written.stderr
    assert "Wrote 20000 bytes at 0x00000000" in written.stdout and not loader.loader.stub
    assert loader.loader.flash.read(0, len(image)) == image
    assert config_untouched(loader.loader.flash)


def test_a_corrupted_block_is_refused_and_retried(chip, tmp_path):
    """Line noise in a block: the stub's checksum check refuses it (0xC1), esptool sends it again."""
    loader, pty = chip
    image = make_image((0, 2, 0), 40_000, seed=1)
    (tmp_path / "fw.bin").write_bytes(image)
    loader.loader.corrupt_blocks = 1
    written = esptool(pty, "write-flash", "0x0", str(tmp_path / "fw.bin"))
    assert written.returncode == 0, written.stdout + written.stderr
    assert loader.loader.flash.read(0, len(image)) == image
    assert config_untouched(loader.loader.flash)


def test_a_transfer_corrupted_on_every_try_fails_clearly(chip, tmp_path, capsys):
    """Line noise that does not go away: esptool's retries of the block all fail the stub's checksum
    check, `floorloop flash` says so, and the config sector beyond the image is untouched."""
    loader, pty = chip
    (tmp_path / "fw.bin").write_bytes(make_image((0, 2, 0), 40_000, seed=2))
    loader.loader.corrupt_blocks = 1000
    assert flash_main(["--port", pty.path, "--image", str(tmp_path / "fw.bin")]) == 1
    err = capsys.readouterr().err
    print(err)
    assert "Bad data checksum" in err and "a block arrived corrupted on the serial line" in err
    assert loader.loader.corrupt_blocks < 1000 - 2  # the block was sent again before esptool gave up
    assert config_untouched(loader.loader.flash)


@pytest.mark.parametrize("chip", [512 * 1024], indirect=True)
def test_an_image_too_big_for_the_flash_is_refused(chip, tmp_path):
    loader, pty = chip
    (tmp_path / "fw.bin").write_bytes(make_image((0, 2, 0), 600_000))
    written = esptool(pty, "write-flash", "0x0", str(tmp_path / "fw.bin"))
    assert written.returncode != 0 and "will not fit in 524288 bytes of flash" in written.stdout + written.stderr
    assert config_untouched(loader.loader.flash)


def test_floorloop_flash_refuses_an_image_beyond_the_sketch_area(chip, tmp_path, capsys):
    """It would reach the file system and the config sector: refused before esptool runs."""
    loader, pty = chip
    (tmp_path / "fw.bin").write_bytes(make_image((0, 2, 0), 1_100_000))
    assert flash_main(["--port", pty.path, "--image", str(tmp_path / "fw.bin")]) == 2
    assert "application area holds 1044464" in capsys.readouterr().err
    assert loader.packets == 0 and config_untouched(loader.loader.flash)


def test_a_baud_rate_the_usb_bridge_cannot_carry_fails_clearly(chip, tmp_path, capsys):
    loader, pty = chip
    (tmp_path / "fw.bin").write_bytes(make_image((0, 2, 0), 20_000))
    assert flash_main(["--port", pty.path, "--image", str(tmp_path / "fw.bin"), "--baud", "3000000"]) == 1
    assert "lower --baud" in capsys.readouterr().err
    assert config_untouched(loader.loader.flash)


def test_a_chip_that_does_not_answer_fails_clearly(tmp_path, capsys):
    silent = Pty()
    (tmp_path / "fw.bin").write_bytes(make_image((0, 2, 0), 20_000))
    try:
        assert flash_main(["--port", silent.path, "--image", str(tmp_path / "fw.bin")]) == 1
    finally:
        silent.close()
    assert "bootloader mode" in capsys.readouterr().err


def test_floorloop_flash_over_a_robots_console_then_it_boots_the_new_version(tmp_path):
    """A robot of the emulated cell reset into its bootloader (the sim's fault): `floorloop flash`
    writes the image, the robot runs it (soft reset) with its config kept and reports its version."""
    cell = load_cell()
    world = World(cell, ports="any", serial=True, flash_dir=str(tmp_path))
    runner = SimRunner(world, "flash-usb", clock="realtime")
    runner.start()
    try:
        robot = world.robots[1]
        with runner.lock:
            world.inject_fault({"kind": "bootloader", "robot_id": 1})
        (tmp_path / "fw.bin").write_bytes(make_image((0, 3, 1), 80_000))
        assert flash_main(["--port", robot.console.path, "--image", str(tmp_path / "fw.bin")]) == 0
        target = OtaTarget(1, robot.ota.address, robot.link.address, sim_robot_key(cell, 1))
        wait_for_version(target, (0, 3, 1), timeout_s=30.0)
        assert robot.firmware.storage()  # the provisioned config came back from the config sector
    finally:
        runner.stop()
        world.close()
