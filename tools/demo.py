"""make demo, until the emulated cell lands: the protocol round trip against the C++ codec, then
the SITL robot process driven over UDP and stopped by its own failsafe."""
from __future__ import annotations

from floorloop.tools import protocol_demo, sitl_demo


def main(argv: list[str] | None = None) -> int:
    failures = protocol_demo.main([])
    print()
    failures += sitl_demo.main([])
    return 1 if failures else 0
