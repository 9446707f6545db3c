"""The hand-run tools fail with a clear message when what they need is missing."""
import pytest

from floorloop.host.secrets import SecretsError, load_secrets
from floorloop.tools import flash


def test_flash_names_the_missing_port(capsys, tmp_path):
    assert flash.main(["--robot", "3", "--port", str(tmp_path / "ttyUSB9")]) == 2
    assert "serial port" in capsys.readouterr().err


def test_flash_names_missing_platformio(capsys, tmp_path, monkeypatch):
    port = tmp_path / "ttyUSB0"
    port.touch()
    monkeypatch.setenv("PATH", str(tmp_path))  # no pio on it
    assert flash.main(["--robot", "3", "--port", str(port)]) == 2
    assert "PlatformIO not found" in capsys.readouterr().err


def test_secrets_file_must_be_private_and_keys_well_formed(tmp_path):
    path = tmp_path / "secrets.toml"
    path.write_text('[robots.3]\nkey = "' + "ab" * 32 + '"\n')
    path.chmod(0o644)
    with pytest.raises(SecretsError, match="chmod 600"):
        load_secrets(path, environ={})
    path.chmod(0o600)
    assert load_secrets(path, environ={}).robot_key(3) == bytes([0xAB]) * 32
    with pytest.raises(SecretsError, match="no key for robot 4"):
        load_secrets(path, environ={}).robot_key(4)
    path.write_text('[robots.3]\nkey = "abcd"\n')
    with pytest.raises(SecretsError, match="32 bytes"):
        load_secrets(path, environ={})


def test_secrets_come_from_the_environment_too():
    secrets = load_secrets(None, environ={"FLOORLOOP_ROBOT_5_KEY": "01" * 32, "FLOORLOOP_WIFI_PASSWORD": "pw"})
    assert secrets.robot_key(5) == bytes([1]) * 32 and secrets.wifi_password == "pw"
