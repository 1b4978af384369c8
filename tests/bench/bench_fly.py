"""Benchmark of ``cfswarm fly --mock``: mocap frame arrival → setpoint handed to cflib.

Run:  python tests/bench/bench_fly.py [--sizes 5,10,25,50] [--mission-s 20]
      [--processes per-drone,2] [--per-dongle 5] [--no-cpu-hold]

For each swarm size and controller-process setting, the whole station flies a mock swarm in real
time, exactly as ``cfswarm fly FLEET --mock --no-live`` does: the emulated Crazyflies behind the
real cflib on fake Crazyradios (``--per-dongle`` drones per dongle: 4 keep 20 Hz setpoints,
20 Hz positions and 5 Hz telemetry within a dongle's budget), the mock mocap at 100 Hz,
the pose bridge, 20 Hz control through the controller processes, the safety supervisor, the
radio hubs and the recorder. Figures, over the mission only:

- **latency**: per setpoint, from the arrival of the mocap frame its view was built from to the
  return of cflib's ``send_hover_setpoint`` for that drone (the hub's own stamps); p50 and p99
  over every drone's setpoints;
- **setpoint Hz / position Hz**: what each emulated firmware decoded per second (hover setpoints;
  extpos, unicast or packed broadcast), the median over the drones and the lowest drone;
- **CPU**: the station's process time plus its controller processes' (``/proc``), per second of
  mission, in cores (1.0 = one core busy). This includes the emulated drones and cflib's radio
  threads, which share the station's process under ``--mock``.

The goal (issue ``cfswarm fly``): p99 < 5 ms at 50 drones on this 2-core machine. Exit status 1
if a flight did not end with every drone landed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from cfswarm.config import load_fleet
from cfswarm.station.flight import Flight, FlightOptions

CONTROL_HZ = 20.0
MOCAP_HZ = 100.0
SPACING_M = 0.6
POSITION_COMMANDS = ("extpos", "extpose", "packed_extpos", "packed_extpose")


def write_fleet(folder: Path, drones: int, per_dongle: int, processes: str,
                cpu_hold: bool) -> Path:
    """A fleet of ``drones`` on a grid, ``per_dongle`` to a Crazyradio, mock mocap at 100 Hz."""
    cols = int(np.ceil(np.sqrt(drones * 1.4)))
    rows = int(np.ceil(drones / cols))
    half_x = max(3.0, (cols - 1) * SPACING_M / 2 + 2.0)
    half_y = max(2.0, (rows - 1) * SPACING_M / 2 + 2.0)
    np.save(folder / "field.npy", np.tile(np.linspace(0.0, 255.0, 80), (60, 1)))
    lines = [
        "fileversion: 1", f"name: bench-{drones}",
        f"arena: {{x_m: [{-half_x}, {half_x}], y_m: [{-half_y}, {half_y}]}}",
        "field: {path: field.npy}",
        f"mocap: {{type: mock, options: {{rate_hz: {MOCAP_HZ:g}}}}}",
        "radio: {extpos_rate_hz: 20, telemetry_rate_hz: 5, connect_timeout_s: 20, "
        "extpos_mode: auto}",
        f"station: {{controller_processes: {processes}, hold_cpu_awake: "
        f"{'true' if cpu_hold else 'false'}}}",
        "recording: {folder: flights}",
        f"defaults: {{altitude_m: 0.5, controller: {{rate_hz: {CONTROL_HZ:g}}}}}",
        "drones:"]
    for i in range(drones):
        x = -(cols - 1) * SPACING_M / 2 + (i % cols) * SPACING_M
        y = -(rows - 1) * SPACING_M / 2 + (i // cols) * SPACING_M
        dongle = i // per_dongle  # dongles 4 channels apart, every drone its own address
        uri = f"radio://{dongle}/{10 + 4 * dongle}/2M/E7E7E7E7{i + 1:02X}"
        lines.append(f"  - {{name: cf{i:02d}, uri: '{uri}', start_m: [{x:.3f}, {y:.3f}]}}")
    path = folder / "fleet.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def controller_cpu_s(pids: set[int]) -> float:
    """utime + stime of live processes, seconds (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / tick


class CpuDuringMission:
    """Samples the station's and its controllers' CPU at the mission's start and end."""

    def __init__(self, flight: Flight) -> None:
        self.flight = flight
        self.start: tuple[float, float] | None = None
        self.end: tuple[float, float] | None = None
        self.pids: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> CpuDuringMission:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _sample(self) -> tuple[float, float]:
        return time.perf_counter(), time.process_time() + controller_cpu_s(self.pids)

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            loop = getattr(self.flight, "_loop", None)
            kinds = [k for _, k, _, _ in self.flight.outcome.events]
            if loop is not None and not self.pids:
                self.pids = {p for p in loop.pool.pids().values() if p is not None}
            if self.start is None and "phase.mission" in kinds and self.pids:
                self.start = self._sample()
            if self.start is not None and self.end is None and "phase.land" in kinds:
                self.end = self._sample()
                return

    def cores(self) -> float:
        if self.start is None or self.end is None:
            return float("nan")
        return (self.end[1] - self.start[1]) / (self.end[0] - self.start[0])


def run(drones: int, processes: str, mission_s: float, per_dongle: int,
        cpu_hold: bool) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="cfswarm-bench-fly-") as tmp:
        folder = Path(tmp)
        fleet = load_fleet(write_fleet(folder, drones, per_dongle, processes, cpu_hold))
        options = FlightOptions(mock=True, duration_s=mission_s, live=False,
                                record_path=folder / "flight.mcap", cache_dir=folder / "toc")
        flight = Flight(fleet, options, out=lambda _line: None)
        with CpuDuringMission(flight) as cpu:
            outcome = flight.run()
        world = outcome.world
        assert world is not None
        samples = flight.latency_samples_ns
        latency = np.concatenate([np.asarray(v, dtype=np.int64) for v in samples.values()]
                                 ) if samples else np.zeros(0, dtype=np.int64)
        sp_hz, pos_hz = [], []
        for d in fleet.drones:
            # Hover setpoints stream during the mission only: their span is the window (on
            # the vehicle's own clock), over which the positions are counted too.
            commands = world.drone(d.uri).commands
            hover = [c.time_ns for c in commands if c.name == "hover"]
            if len(hover) < 2:
                sp_hz.append(0.0)
                pos_hz.append(0.0)
                continue
            span_s = (hover[-1] - hover[0]) / 1e9
            sp_hz.append((len(hover) - 1) / span_s)
            pos_hz.append(sum(c.name in POSITION_COMMANDS and hover[0] <= c.time_ns < hover[-1]
                              for c in commands) / span_s)
        landed = all(p == "landed" for p in outcome.phases.values())
        p50, p99 = (np.percentile(latency, [50, 99]) / 1e6) if len(latency) else (np.nan,) * 2
        return {"p50": float(p50), "p99": float(p99), "samples": float(len(latency)),
                "sp_med": float(np.median(sp_hz)), "sp_min": float(np.min(sp_hz)),
                "pos_med": float(np.median(pos_hz)), "pos_min": float(np.min(pos_hz)),
                "cores": cpu.cores(), "landed": float(landed), "exit": float(outcome.exit_code),
                "hold": float(flight.cpu_hold_held)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--sizes", default="5,10,25,50", help="comma-separated swarm sizes")
    parser.add_argument("--mission-s", type=float, default=20.0, help="mission length per run")
    parser.add_argument("--processes", default="per-drone,2",
                        help="station.controller_processes settings to compare")
    parser.add_argument("--per-dongle", type=int, default=4, help="drones per Crazyradio")
    parser.add_argument("--no-cpu-hold", action="store_true",
                        help="station.hold_cpu_awake: false (the baseline of the PM QoS hold)")
    args = parser.parse_args(argv)
    print(f"cfswarm fly --mock, mission {args.mission_s:g} s per row, mocap {MOCAP_HZ:g} Hz, "
          f"control {CONTROL_HZ:g} Hz, {args.per_dongle} drones per dongle; "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, python "
          f"{sys.version.split()[0]}")
    print(f"{'drones':>6} {'processes':>10} {'hold':>4} {'p50 ms':>7} {'p99 ms':>7} "
          f"{'setpoints':>9} {'sp Hz med/min':>13} {'pos Hz med/min':>14} {'cores':>6}")
    failed = False
    for drones in (int(s) for s in args.sizes.split(",")):
        for processes in args.processes.split(","):
            r = run(drones, processes, args.mission_s, args.per_dongle, not args.no_cpu_hold)
            failed |= not r["landed"]
            print(f"{drones:6d} {processes:>10} {'yes' if r['hold'] else 'no':>4} "
                  f"{r['p50']:7.2f} {r['p99']:7.2f} {int(r['samples']):9d} "
                  f"{r['sp_med']:6.1f}/{r['sp_min']:<6.1f} {r['pos_med']:7.1f}/{r['pos_min']:<6.1f}"
                  f" {r['cores']:6.2f}" + ("" if r["landed"] else "  NOT ALL LANDED"),
                  flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
