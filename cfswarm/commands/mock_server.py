"""``cfswarm mock-server``: the fleet's drones, emulated, on ``udp://127.0.0.1`` ports for cflib.

Each drone of the fleet becomes an emulated Crazyflie (:func:`cfswarm.mock.mock_radio` on a real
clock) served by :func:`cfswarm.mock.adapters.udp.udp_mock_server`, so an unmodified cflib script
reaches it at ``udp://127.0.0.1:<port>`` (ports from ``--base-port`` up in fleet order; a drone
whose fleet URI is already ``udp://…:PORT`` keeps its port). Runs until Ctrl-C or ``--seconds``.
"""

from __future__ import annotations

import argparse
import errno
import threading
from pathlib import Path

from cfswarm.clock import RealClock
from cfswarm.commands._args import non_negative_int, positive_float
from cfswarm.config import FleetConfig, load_fleet
from cfswarm.errors import UsageError
from cfswarm.mock import mock_radio
from cfswarm.mock.adapters.udp import DEFAULT_BASE_PORT, UdpMockServer

NAME = "mock-server"
HELP = "serve the fleet's drones, emulated, on udp://127.0.0.1 ports for any cflib script"
PROG = f"cfswarm {NAME}"
_MAX_PORT = 65535


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("fleet", type=Path, metavar="FLEET", help="fleet file (fleet.yaml)")
    parser.add_argument("--base-port", type=non_negative_int, default=DEFAULT_BASE_PORT,
                        metavar="PORT", help=f"UDP port of the first drone, the next drones on "
                        f"the following ports (default {DEFAULT_BASE_PORT}, the first port "
                        f"cflib's udp:// scan probes)")
    parser.add_argument("--seconds", type=positive_float, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C)")
    parser.add_argument("--seed", type=non_negative_int, default=0, metavar="K",
                        help="seed of the emulated sensor noise and radio loss (default 0)")


def run(args: argparse.Namespace) -> int:
    fleet = load_fleet(args.fleet)
    if not 1024 <= args.base_port <= _MAX_PORT - len(fleet.drones) + 1:
        raise UsageError(f"--base-port {args.base_port}: the {len(fleet.drones)} drones need "
                         f"ports from 1024 to {_MAX_PORT}", prog=PROG)
    # dongles=0: the drones are reached over UDP only, no fake Crazyradio is plugged in
    with mock_radio(fleet, clock=RealClock(), seed=args.seed, dongles=0) as world:
        server = UdpMockServer(world.world, base_port=args.base_port)
        try:
            server.start()
        except OSError as exc:
            raise UsageError(_bind_error(exc), prog=PROG) from None
        try:
            _print_mapping(fleet, server, args.seconds)
            threading.Event().wait(args.seconds)  # None: until Ctrl-C
        except KeyboardInterrupt:
            pass  # Ctrl-C is how a dry run ends
        finally:
            server.stop()
    print("mock-server: stopped, every port closed", flush=True)
    return 0


def _bind_error(exc: OSError) -> str:
    text = exc.strerror or str(exc)
    if exc.errno == errno.EADDRINUSE:
        return f"{text.rstrip('.')} (another mock-server? choose another --base-port)"
    return text


def _print_mapping(fleet: FleetConfig, server: UdpMockServer, seconds: float | None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"cfswarm mock-server: {fleet.name}, {len(fleet.drones)} emulated drones")
    table.add_column("drone", style="bold")
    table.add_column("cflib URI")
    table.add_column("fleet URI", style="dim")
    for drone in fleet.drones:
        table.add_row(drone.name, server.udp_uri(drone.uri), drone.uri)
    console = Console()
    console.print(table)
    until = f"for {seconds:g} s" if seconds is not None else "until Ctrl-C"
    console.print(f"serving {until}; open the URIs above with cflib "
                  f"(cflib.crtp.init_drivers(), then SyncCrazyflie(uri))")
    console.file.flush()
