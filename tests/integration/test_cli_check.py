"""``cfswarm check`` through the real CLI entry point: output, JSON, exit status, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cfswarm.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def example(tmp_path: Path) -> Path:
    """A copy of the example fleet with its own small field file."""
    shutil.copy(REPO / "fleet.yaml", tmp_path / "fleet.yaml")
    (tmp_path / "fields").mkdir()
    np.save(tmp_path / "fields" / "heat.npy", np.tile(np.linspace(0.0, 255.0, 65), (40, 1)))
    return tmp_path / "fleet.yaml"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(["check", *argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_the_example_is_valid_and_its_radio_plan_fits(capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    status, out, err = run(capsys, str(REPO / "fleet.yaml"))
    assert (status, err) == (0, "")
    for text in ("lab-six", "valid", "6.5 m × 4 m", "fields/heat.npy", "preset real-dm",
                 "method dm", "Radio plan", "cf01 cf02 cf03", "80/2M", "90/2M", "unicast",
                 "radio plan fits"):
        assert text in out, text
    assert "warning" not in out


def test_json_prints_one_object(capsys: pytest.CaptureFixture[str], example: Path) -> None:
    status, out, err = run(capsys, "--json", str(example))
    assert (status, err) == (0, "")
    data = json.loads(out)
    assert data["valid"] is True and data["fleet"] == "lab-six"
    assert [d["name"] for d in data["drones"]] == [f"cf0{i}" for i in range(1, 7)]
    assert data["controller"]["preset"] == "real-dm" and data["controller"]["method"] == "dm"
    plan = data["radio_plan"]
    assert [(d["dongle"], d["channels"], d["drones"]) for d in plan["dongles"]] == [
        ("0", [80], ["cf01", "cf02", "cf03"]), ("1", [90], ["cf04", "cf05", "cf06"])]
    assert plan["fits"] is True and plan["warnings"] == []


def test_a_plan_over_budget_warns_but_is_valid(capsys: pytest.CaptureFixture[str],
                                               example: Path) -> None:
    text = example.read_text(encoding="utf-8")
    example.write_text(text.replace("extpos_rate_hz: 30", "extpos_rate_hz: 100")
                       .replace("extpos_mode: auto", "extpos_mode: unicast"), encoding="utf-8")
    status, out, _ = run(capsys, str(example))
    assert status == 0
    assert "warning: dongle 0 must carry 396 packets/s (unicast extpos), over its budget" in (
        " ".join(out.split()))
    assert "radio plan does not fit" in out


def test_an_invalid_fleet_lists_every_problem_and_exits_2(
        capsys: pytest.CaptureFixture[str], example: Path) -> None:
    text = example.read_text(encoding="utf-8")
    text = text.replace("    uri: radio://1/90/2M/E7E7E7E704", "    uri: radio://1/81/2M/E7E7E7E704")
    text = text.replace("  altitude_m: 0.5 ", "  altitude_m: 2.5 ")
    example.write_text(text, encoding="utf-8")
    lines = {n + 1: line for n, line in enumerate(text.splitlines())}
    altitude_line = next(n for n, line in lines.items() if "altitude_m: 2.5" in line)
    uri_line = next(n for n, line in lines.items() if "radio://1/81" in line)
    status, out, err = run(capsys, str(example))
    assert (status, out) == (2, "")
    assert err.splitlines() == [
        f"{example}:{altitude_line} defaults.altitude_m: altitude 2.5 m is not below the "
        "geofence ceiling safety.geofence.z_max_m = 1.5 m",
        f"{example}:{uri_line} drones[3].uri: dongle 1 on channel 81 is 1 channel from dongle 0 "
        "on channel 80 (drones[0] cf01); two Crazyradios must be at least 2 channels apart at 2M",
    ]


def test_json_of_an_invalid_fleet(capsys: pytest.CaptureFixture[str], example: Path) -> None:
    example.write_text(example.read_text(encoding="utf-8").replace("prefer: low", "prefer: up"),
                       encoding="utf-8")
    status, out, _ = run(capsys, "--json", str(example))
    assert status == 2
    data = json.loads(out)
    assert data["valid"] is False
    assert [(p["key"], p["message"]) for p in data["problems"]] == [
        ("field.prefer", "must be 'low' or 'high', got 'up'")]


@pytest.mark.parametrize(("name", "content", "says"), [
    ("missing.yaml", None, "missing.yaml: no such file"),
    ("notes.txt", "this is: [not yaml\n", "notes.txt:2: not valid YAML"),
    ("list.yaml", "- cf01\n- cf02\n", "list.yaml:1: the top level must be a mapping of sections"),
    ("binary.yaml", b"\x89PNG\r\n\x1a\n\x00\x00", "binary.yaml: not a text file"),
    ("empty.yaml", "", "empty.yaml: the file is empty"),
    (".", None, ": is a folder, not a fleet file"),
])
def test_bad_input_gives_one_clear_message(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                           name: str, content: str | bytes | None,
                                           says: str) -> None:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content, encoding="utf-8")
    status, out, err = run(capsys, str(path))
    assert (status, out) == (2, "")
    assert len(err.splitlines()) == 1 and says in err
    assert "Traceback" not in err


def test_missing_argument_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    status, _, err = run(capsys)
    assert status == 2 and "FLEET" in err and "Traceback" not in err
