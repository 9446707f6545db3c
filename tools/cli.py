"""The `floorloop` command. Subcommands arrive with the issues that build them."""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop", description="Robot cells: firmware, host stack, emulator.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.add_parser("demo", help="the smoke demo: the protocol round trip against the C++ codec over UDP")
    commands.add_parser("bench", help="the benchmarks, as ratios against baselines measured in the same run")
    args = parser.parse_args(argv)
    if args.command == "demo":
        from .protocol_demo import main as demo
        return demo()
    if args.command == "bench":
        from .bench import main as bench
        bench()
        return 0
    parser.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
