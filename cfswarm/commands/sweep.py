"""Placeholder while this command is being written."""

import argparse

NAME = "sweep"
HELP = "(being written)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    return 1
