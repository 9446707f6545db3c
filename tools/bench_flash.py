"""Flashing benchmarks against the emulated cell (`floorloop sim`, reference six-robot cell):
- USB: a 400 kB image written by esptool at 460800 baud through a robot's console pty (the emulated
  loader takes bytes at the baud rate), against the theoretical time of the bytes esptool sends
  (the compressed image, 10 bits a byte);
- OTA: the six robots updated (canary, then five at once) against six times one robot's update.

    python -m floorloop.tools.bench_flash
"""
from __future__ import annotations

import contextlib
import io
import re
import tempfile
import time
import zlib
from pathlib import Path

from floorloop.cells.description import DEFAULT_CELL
from floorloop.protocol.firmware_image import make_image
from floorloop.tools.cell_session import emulated_cell
from floorloop.tools.flash import esptool_command, run_esptool
from floorloop.tools.ota import OtaTarget, rollout, update

USB_IMAGE_BYTES = 400_000
USB_BAUD = 460800
OTA_IMAGE_BYTES = 300_000


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main() -> int:
    with emulated_cell(DEFAULT_CELL.with_name("reference_six.toml"), cameras=False) as (sim, _), \
            tempfile.TemporaryDirectory() as scratch:
        endpoints = sim.endpoints
        image = make_image((0, 9, 0), USB_IMAGE_BYTES, label="bench")
        path = Path(scratch) / "fw.bin"
        path.write_bytes(image)
        sim.inject({"kind": "bootloader", "robot_id": 0})
        start = time.monotonic()
        output = io.StringIO()
        with contextlib.redirect_stdout(output):
            run_esptool(esptool_command(endpoints["consoles"]["0"], str(path), USB_BAUD))
        usb_s = time.monotonic() - start
        print(output.getvalue())
        # esptool's own time for the data blocks (after connecting, the stub's upload at 115200, the baud change)
        write_s = float(re.search(r"Wrote \d+ bytes .* in ([\d.]+) seconds", output.getvalue()).group(1))
        on_line = len(zlib.compress(image, 9))
        theory_s = on_line * 10 / USB_BAUD
        targets = [OtaTarget(i, _address(endpoints["ota"][str(i)]), _address(endpoints["robots"][str(i)]),
                             bytes.fromhex(endpoints["robot_keys"][str(i)])) for i in range(6)]
        ota_image = make_image((0, 9, 1), OTA_IMAGE_BYTES, label="bench-ota")
        start = time.monotonic()
        update(targets[1], ota_image, (0, 9, 1), timeout_s=60.0)
        one_s = time.monotonic() - start
        fleet_image = make_image((0, 9, 2), OTA_IMAGE_BYTES, label="bench-ota")
        start = time.monotonic()
        rollout(targets, fleet_image, (0, 9, 2), parallel=5, timeout_s=60.0)
        six_s = time.monotonic() - start
    print(f"USB flash, {USB_IMAGE_BYTES / 1000:.0f} kB image ({on_line / 1000:.0f} kB compressed) at {USB_BAUD} baud, "
          f"whole esptool run: {usb_s:.2f} s; theoretical transfer {theory_s:.2f} s; ratio {usb_s / theory_s:.2f}; "
          f"esptool's write {write_s:.1f} s, ratio {write_s / theory_s:.2f}")
    print(f"OTA, {OTA_IMAGE_BYTES / 1000:.0f} kB image: one robot {one_s:.2f} s (transfer and reboot); six robots "
          f"(canary, then 5 at once) {six_s:.2f} s; against six times one: ratio {six_s / (6 * one_s):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
