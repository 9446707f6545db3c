"""Fixtures of the cross-component tests."""
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).parents[1]
SITL_BINARY = REPO / "build" / "firmware" / "floorloop_robot_sitl"
ROBOT_ID = 3
ROBOT_KEY = bytes(range(0x40, 0x60))  # test_sitl_process.py uses the same


@dataclass
class SitlProcess:
    udp: tuple[str, int]
    console: str
    storage: Path
    process: subprocess.Popen


@pytest.fixture
def secrets_file(tmp_path) -> Path:
    path = tmp_path / "secrets.toml"
    path.write_text(f'[wifi]\npassword = "cell-password"\n\n[robots.{ROBOT_ID}]\nkey = "{ROBOT_KEY.hex()}"\n')
    path.chmod(0o600)
    return path


@pytest.fixture
def sitl_robot(tmp_path):
    """The stand-alone SITL robot process (make build makes it), on a free loopback port."""
    if not SITL_BINARY.exists():
        raise FileNotFoundError(f"{SITL_BINARY} is missing: run make build")
    storage = tmp_path / "robot.cfg"
    process = subprocess.Popen([str(SITL_BINARY), "--bind", "127.0.0.1", "--port", "0", "--storage", str(storage)],
                               stdout=subprocess.PIPE, text=True)
    try:
        words = process.stdout.readline().split()  # sitl robot: udp ADDR:PORT console PTY
        host, port = words[3].rsplit(":", 1)
        yield SitlProcess((host, int(port)), words[5], storage, process)
    finally:
        process.terminate()
        process.wait(timeout=5)
