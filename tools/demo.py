"""make demo: the protocol round trip against the C++ codec; the SITL robot process driven over UDP
and stopped by its own failsafe; then the emulated cell with the host controller sending three
robots to floor targets, with the final errors from the emulator's ground truth."""
from __future__ import annotations

from floorloop.tools import cell_demo, protocol_demo, sitl_demo


def main(argv: list[str] | None = None) -> int:
    failures = 0
    for part in (protocol_demo, sitl_demo, cell_demo):
        failures += part.main([])
        print()
    return 1 if failures else 0
