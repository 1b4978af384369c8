"""The ``cfswarm`` command: one thin sub-command module per job in :mod:`cfswarm.commands`.

Every error a user can cause ends here as one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn, Protocol, cast

from cfswarm import __version__
from cfswarm.errors import CfswarmError, UsageError

# Sub-command modules, in the order `cfswarm --help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "cfswarm.commands.check",
    "cfswarm.commands.fly",
    "cfswarm.commands.sim",
    "cfswarm.commands.sweep",
    "cfswarm.commands.field",
    "cfswarm.commands.mock_server",
    "cfswarm.commands.mocap",
    "cfswarm.commands.replay",
    "cfswarm.commands.report",
    "cfswarm.commands.recover",
    "cfswarm.commands.scan",
    "cfswarm.commands.status",
    "cfswarm.commands.reboot",
    "cfswarm.commands.param",
)


class Command(Protocol):
    NAME: str
    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line and a UsageError (exit status 2)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')", prog=self.prog)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cfswarm", description="Crazyflie swarm ground station for "
                     "Karagüzel's collective foraging method.")
    parser.add_argument("--version", action="version", version=f"cfswarm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module_name in COMMAND_MODULES:
        command = cast(Command, importlib.import_module(module_name))
        p = sub.add_parser(command.NAME, help=command.HELP, description=command.HELP)
        command.add_arguments(p)
        p.set_defaults(_run=command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        args, extra = build_parser().parse_known_args(argv)
        if extra:  # name the sub-command whose flags these are not
            prog = f"cfswarm {args.command}"
            raise UsageError(f"unrecognized arguments: {' '.join(extra)} (see '{prog} --help')",
                             prog=prog)
        status: int = args._run(args)
        return status
    except UsageError as exc:
        print(f"{exc.prog}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except CfswarmError as exc:
        # a ConfigError lists one problem per line, each already naming its file and line
        print(str(exc) if "\n" in str(exc) else f"cfswarm: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("cfswarm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 141


if __name__ == "__main__":
    raise SystemExit(main())
