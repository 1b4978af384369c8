"""The ``station`` section: controller processes and the CPU wake-up hold."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cfswarm.config import FleetConfig, StationConfig, parse_fleet
from cfswarm.errors import ConfigError

TEXT = """\
fileversion: 1
arena: {x_m: [-2, 2], y_m: [-2, 2]}
field: {path: f.npy}
mocap: {type: mock}
drones:
  - {name: cf01, uri: 'radio://0/80/2M/E7E7E7E701'}
"""


def parse(tmp_path: Path, station: str = "") -> FleetConfig:
    np.save(tmp_path / "f.npy", np.tile(np.linspace(0.0, 255.0, 10), (10, 1)))
    return parse_fleet(TEXT + station, tmp_path / "fleet.yaml")


def test_the_default_is_one_process_per_drone_and_the_cpus_held_awake(tmp_path: Path) -> None:
    assert parse(tmp_path).station == StationConfig(controller_processes=None,
                                                    hold_cpu_awake=True)


@pytest.mark.parametrize(("text", "processes", "hold"), [
    ("station: {controller_processes: per-drone}\n", None, True),
    ("station: {controller_processes: 2, hold_cpu_awake: false}\n", 2, False),
])
def test_the_settings_are_read(tmp_path: Path, text: str, processes: int | None,
                               hold: bool) -> None:
    station = parse(tmp_path, text).station
    assert (station.controller_processes, station.hold_cpu_awake) == (processes, hold)


@pytest.mark.parametrize(("value", "why"), [
    ("0", "must be 'per-drone' or greater than or equal to 1, got 0"),
    ("all", "must be 'per-drone' or an integer, got 'all'"),
    ("1.5", "must be 'per-drone' or an integer, got 1.5"),
])
def test_a_bad_process_count_is_one_line_naming_the_key(tmp_path: Path, value: str,
                                                         why: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse(tmp_path, f"station: {{controller_processes: {value}}}\n")
    # one line for the key, not one per member of the union (per-drone | a count)
    assert str(info.value).splitlines() == [
        f"{tmp_path / 'fleet.yaml'}:7 station.controller_processes: {why}"]
