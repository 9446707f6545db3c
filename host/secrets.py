"""Robot keys and the Wi-Fi password: from a secrets file (TOML) or the environment, never the cell file.

    [wifi]
    password = "..."

    [robots.3]
    key = "000102...1f"        # 64 hex digits: the robot's 32-byte protocol key

The environment overrides the file: FLOORLOOP_WIFI_PASSWORD, FLOORLOOP_ROBOT_<id>_KEY.
"""
from __future__ import annotations

import os
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

KEY_SIZE = 32


class SecretsError(ValueError):
    """The secrets file or environment is missing something, or holds a malformed key."""


@dataclass(frozen=True)
class Secrets:
    wifi_password: str | None = None
    robot_keys: dict[int, bytes] = field(default_factory=dict)

    def robot_key(self, robot_id: int) -> bytes:
        try:
            return self.robot_keys[robot_id]
        except KeyError:
            raise SecretsError(f"no key for robot {robot_id} in the secrets file or FLOORLOOP_ROBOT_{robot_id}_KEY")


def parse_key(text: str, where: str) -> bytes:
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise SecretsError(f"{where}: the key is not hex") from None
    if len(key) != KEY_SIZE:
        raise SecretsError(f"{where}: a key is {KEY_SIZE} bytes (64 hex digits), not {len(key)}")
    return key


def load_secrets(path: str | os.PathLike | None = None, environ: dict[str, str] | None = None) -> Secrets:
    environ = os.environ if environ is None else environ
    raw: dict = {}
    if path is not None:
        path = Path(path)
        if path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise SecretsError(f"{path} is readable by others; chmod 600 it")
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    keys = {int(robot_id): parse_key(entry["key"], f"{path} [robots.{robot_id}]")
            for robot_id, entry in raw.get("robots", {}).items()}
    for name, value in environ.items():
        if name.startswith("FLOORLOOP_ROBOT_") and name.endswith("_KEY"):
            robot_id = name[len("FLOORLOOP_ROBOT_"):-len("_KEY")]
            if robot_id.isdigit():
                keys[int(robot_id)] = parse_key(value, name)
    password = environ.get("FLOORLOOP_WIFI_PASSWORD", raw.get("wifi", {}).get("password"))
    return Secrets(wifi_password=password, robot_keys=keys)
