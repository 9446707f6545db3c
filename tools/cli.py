"""The `floorloop` command."""
import argparse


def main(argv=None):
    parser = argparse.ArgumentParser(prog="floorloop")
    parser.parse_args(argv)
