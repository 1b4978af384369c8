"""``parse_fleet(..., field=)``: a ready-made field instead of reading ``field.path``; the rest
of the file is validated exactly as without it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cfswarm.arena import Arena
from cfswarm.config import load_fleet, parse_fleet
from cfswarm.errors import ConfigError
from cfswarm.field import ScalarField, load_field

ARENA = Arena(x_min=-3.25, x_max=3.25, y_min=-2.0, y_max=2.0)


def fleet_text(field_section: str = "{path: fields/missing.npy, prefer: high}",
               uri: str = "radio://0/80/2M/E7E7E7E701") -> str:
    return ("fileversion: 1\n"
            "arena: {x_m: [-3.25, 3.25], y_m: [-2.0, 2.0]}\n"
            f"field: {field_section}\n"
            "mocap: {type: mock}\n"
            "drones:\n"
            f"  - {{name: cf1, uri: '{uri}', start_m: [0.0, 0.0]}}\n")


@pytest.fixture
def ready_field(tmp_path: Path) -> ScalarField:
    np.save(tmp_path / "other.npy", np.tile(np.linspace(0.0, 10.0, 33), (20, 1)))
    return load_field(tmp_path / "other.npy", ARENA, prefer="high")


def problems(err: pytest.ExceptionInfo[ConfigError]) -> list[str]:
    return [f"{p.key_path}: {p.message}" for p in err.value.problems]


def test_a_ready_field_is_used_and_its_file_need_not_exist(
        tmp_path: Path, ready_field: ScalarField) -> None:
    fleet = parse_fleet(fleet_text(), tmp_path / "fleet.yaml", field=ready_field)
    assert fleet.field is ready_field
    settings = fleet.field_settings
    assert settings.path == (tmp_path / "fields" / "missing.npy").absolute()
    assert (settings.prefer, settings.value_range) == ("high", None)
    assert [d.name for d in fleet.drones] == ["cf1"] and fleet.source_text == fleet_text()


def test_without_a_field_the_missing_file_is_still_a_problem_at_field_path(
        tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        parse_fleet(fleet_text(), tmp_path / "fleet.yaml")
    assert any(p.startswith("field.path") for p in problems(err)), problems(err)


def test_the_rest_is_validated_as_always(tmp_path: Path, ready_field: ScalarField) -> None:
    with pytest.raises(ConfigError) as err:
        parse_fleet(fleet_text(uri="radio://0/999/2M/E7E7E7E701"), tmp_path / "fleet.yaml",
                    field=ready_field)
    assert any("drones" in p for p in problems(err)), problems(err)


def test_the_field_section_itself_is_still_validated(
        tmp_path: Path, ready_field: ScalarField) -> None:
    with pytest.raises(ConfigError) as err:
        parse_fleet(fleet_text("{path: fields/missing.npy, prefer: sideways}"),
                    tmp_path / "fleet.yaml", field=ready_field)
    assert any(p.startswith("field.prefer") for p in problems(err)), problems(err)


def test_load_fleet_passes_the_field_on(tmp_path: Path, ready_field: ScalarField) -> None:
    (tmp_path / "fleet.yaml").write_text(fleet_text(), encoding="utf-8")
    assert load_fleet(tmp_path / "fleet.yaml", field=ready_field).field is ready_field
    with pytest.raises(ConfigError):
        load_fleet(tmp_path / "fleet.yaml")
