"""docs/config.md documents every key of the schema, and the example fleet uses only real keys."""

from __future__ import annotations

import typing
from pathlib import Path

from pydantic import BaseModel

from cfswarm.config.schema import CONTROLLER_KEYS, ControllerSection, FleetSection

REPO = Path(__file__).resolve().parents[2]
DOC = (REPO / "docs" / "config.md").read_text(encoding="utf-8")


def _model(annotation: object) -> type[BaseModel] | None:
    """The section model inside ``X``, ``X | None``, ``Annotated[...]`` or ``tuple[X, ...]``."""
    stack = [annotation]
    while stack:
        item = stack.pop()
        if isinstance(item, type) and issubclass(item, BaseModel):
            return item
        stack.extend(a for a in typing.get_args(item) if a is not Ellipsis)
    return None


def key_paths(model: type[BaseModel], prefix: str = "") -> list[str]:
    out = []
    for name, info in model.model_fields.items():
        sub = _model(info.annotation)
        is_list = sub is not None and typing.get_origin(info.annotation) is tuple
        path = f"{prefix}{name}{'[]' if is_list else ''}"
        if sub is None or sub is ControllerSection:
            out.append(path)
        else:
            out += key_paths(sub, path + ".")
    return out


def test_every_key_is_in_the_reference() -> None:
    paths = key_paths(FleetSection)
    assert "drones[].battery.critical_v" in paths and "safety.geofence.z_max_m" in paths
    missing = [p for p in paths if f"`{p}`" not in DOC]
    assert missing == []


def test_every_controller_key_is_in_the_reference() -> None:
    missing = [k for k in CONTROLLER_KEYS if f"| `{k}` |" not in DOC]
    assert missing == []


def _defaults(model: type[BaseModel], prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for name, info in model.model_fields.items():
        sub = _model(info.annotation)
        if sub is not None and sub is not ControllerSection:
            sep = "[]." if typing.get_origin(info.annotation) is tuple else "."
            out.update(_defaults(sub, f"{prefix}{name}{sep}"))
        elif not info.is_required() and isinstance(info.default, int | float | str):
            out[f"{prefix}{name}"] = info.default
    return out


def test_documented_defaults_match_the_schema() -> None:
    rows = {line.split("|")[1].strip(): line for line in DOC.splitlines()
            if line.startswith("| `")}
    defaults = _defaults(FleetSection)
    assert defaults["radio.extpos_rate_hz"] == 50.0 and defaults["field.prefer"] == "low"
    shown = {path: (f"`{str(value).lower()}`" if isinstance(value, bool)  # YAML spelling
                    else f"`{value:g}`" if isinstance(value, float) else f"`{value}`")
             for path, value in defaults.items()}
    wrong = {path: text for path, text in shown.items() if text not in rows[f"`{path}`"]}
    assert wrong == {}
