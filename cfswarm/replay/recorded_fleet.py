"""The fleet a recording was made with, rebuilt from the fleet text stored in it.

The field file the text names may not exist on the machine that reads the recording, so the
field is taken from the recorded ``/field`` channel instead: it is what the run flew over. The
config loader has no hook for a ready-made field, so the text is re-parsed with ``field.path``
pointing at a temporary ``.npy`` copy of the recorded values (and ``field.value_range`` fixed to
the recorded range, so the normalisation is the recorded one), then the recorded field and the
original text and field settings are put back into the result.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cfswarm.config import FieldSettings, FleetConfig, parse_fleet
from cfswarm.errors import ConfigError
from cfswarm.field import ScalarField
from cfswarm.record import Recording, RecordingError


def fleet_text(recording: Recording) -> tuple[str, Path] | None:
    """(fleet text, the path it was loaded from) as recorded, or None for a run without one."""
    fleet = recording.metadata.get("fleet")
    if not fleet or not fleet.get("text"):
        return None
    return fleet["text"], Path(fleet.get("path") or "fleet.yaml")


def recorded_fleet(recording: Recording) -> FleetConfig | None:
    """The recorded fleet with the recorded field; None if the recording holds no fleet text.

    Raises RecordingError (naming the file) if the text no longer validates, or if there is no
    recorded field and the field file it names cannot be read here.
    """
    found = fleet_text(recording)
    if found is None:
        return None
    text, path = found
    field = recording.field()
    try:
        if field is None:
            return parse_fleet(text, path)
        return _with_recorded_field(text, path, field)
    except ConfigError as exc:
        problems = "; ".join(str(p) for p in exc.problems)
        hint = "" if field is not None else " (and the recording has no /field channel)"
        raise RecordingError(f"recording {recording.path}: its fleet text {path} does not load "
                             f"here{hint}: {problems}") from None


def _with_recorded_field(text: str, path: Path, field: ScalarField) -> FleetConfig:
    data: Any = yaml.safe_load(text)
    section = data.get("field") if isinstance(data, dict) else None
    if not isinstance(section, dict):  # let the loader word the problem
        return parse_fleet(text, path)
    original = dict(section)
    with tempfile.TemporaryDirectory(prefix="cfswarm-field-") as folder:
        copy = Path(folder) / "recorded_field.npy"
        np.save(copy, np.asarray(field.values))
        section["path"] = str(copy)
        section["value_range"] = [field.value_min, field.value_max]
        fleet = parse_fleet(yaml.safe_dump(data, sort_keys=False), path)
    range_ = original.get("value_range")
    settings = FieldSettings(
        path=fleet.path.parent / str(original.get("path", "")), prefer=field.prefer,
        noise=field.noise,
        value_range=(float(range_[0]), float(range_[1])) if isinstance(range_, list) else None)
    return dataclasses.replace(fleet, source_text=text, field=field, field_settings=settings)
