"""Resolve a controller block (preset + method + alignment + overrides) into MethodParams.

Layers are merged key by key (``defaults.controller`` first, then a drone's ``controller``), then
the merged result is range-checked once, so a value is judged the same wherever it was set. A
problem is reported at the key that set the offending value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cfswarm.config.yamlsource import KeyPath
from cfswarm.method.params import ALIGNMENT_COUNTERPART, PRESETS, MethodParams, preset

DEFAULT_PRESET = "real-dm"

U_MAX_LIMIT_M_S = 1.0
"""Fastest horizontal speed (m/s) cfswarm will command. The Crazyflie's PID position controller
limits the velocity it commands itself to ``xVelMax``/``yVelMax`` = ``PID_POS_VEL_X_MAX`` = 1.0 m/s
(bitcraze/crazyflie-firmware ``src/modules/src/controller/position_controller_pid.c``, value in
``src/platform/interface/platform_defaults_cf2.h``; older firmware: ``xyVelMax = 1.0f``). Velocity
setpoints bypass that clamp, so above it a drone flies outside the envelope its firmware is tuned
for."""

RATE_MAX_HZ = 100.0
"""Highest control (setpoint) rate; the radio plan judges whether the radios can carry it."""


@dataclass(frozen=True)
class ControllerLayer:
    """The keys one controller block sets (None-valued keys left out) and where it is."""

    path: KeyPath
    values: Mapping[str, Any]


@dataclass(frozen=True)
class ControllerProblem:
    path: KeyPath
    message: str
    layer: int
    """Index of the layer the problem is attributed to."""


@dataclass(frozen=True)
class ResolvedController:
    params: MethodParams | None
    """None when the block cannot be resolved (unknown preset)."""
    preset_name: str
    problems: tuple[ControllerProblem, ...]


def method_param_problems(p: MethodParams) -> list[tuple[tuple[str, ...], str]]:
    """Range problems of resolved parameters: (the parameter names involved, message)."""
    out: list[tuple[tuple[str, ...], str]] = []
    positive = ("epsilon", "proximal_range_m", "alignment_range_m", "k1", "k2",
                "omega_max_rad_s", "u_max_m_s", "l0_m", "boundary_range_m", "sigma_flock_m",
                "sigma_min_m", "sigma_max_m", "sm_exponent", "rate_hz")
    non_negative = ("alpha", "beta", "gamma", "u_c_m_s", "k_rep", "sm_strength")
    for name in positive + non_negative:
        value = getattr(p, name)
        if not math.isfinite(value):
            out.append(((name,), f"must be a finite number, got {value:g}"))
        elif name in positive and value <= 0.0:
            out.append(((name,), f"must be greater than 0, got {value:g}"))
        elif name in non_negative and value < 0.0:
            out.append(((name,), f"must be 0 or more, got {value:g}"))
    if p.u_max_m_s > U_MAX_LIMIT_M_S:
        out.append((("u_max_m_s",),
                    f"U_max {p.u_max_m_s:g} m/s is above the {U_MAX_LIMIT_M_S} m/s a Crazyflie's "
                    "position controller is limited to (firmware PID_POS_VEL_X_MAX)"))
    if 0.0 <= p.u_c_m_s and 0.0 < p.u_max_m_s < p.u_c_m_s:
        out.append((("u_c_m_s", "u_max_m_s"),
                    f"u_c {p.u_c_m_s:g} m/s must not exceed u_max {p.u_max_m_s:g} m/s"))
    if 0.0 < p.sigma_max_m <= p.sigma_min_m:
        out.append((("sigma_min_m", "sigma_max_m"),
                    f"sigma_min {p.sigma_min_m:g} m must be below sigma_max {p.sigma_max_m:g} m"))
    if p.sm_strength > 1.0:
        out.append((("sm_strength",), f"must be between 0 and 1, got {p.sm_strength:g}"))
    if p.rate_hz > RATE_MAX_HZ:
        out.append((("rate_hz",), f"must be at most {RATE_MAX_HZ:g} Hz, got {p.rate_hz:g}"))
    return out


def resolve_controller(layers: Sequence[ControllerLayer]) -> ResolvedController:
    """Merge ``layers`` (least specific first) and resolve them with :func:`preset`."""
    values: dict[str, Any] = {}
    source: dict[str, tuple[int, KeyPath]] = {}
    for index, layer in enumerate(layers):
        for key, value in layer.values.items():
            values[key] = value
            source[key] = (index, (*layer.path, key))
    preset_name: str = values.pop("preset", DEFAULT_PRESET)
    preset_at = source.get("preset", (0, (*layers[0].path, "preset")))

    def problem(key: str, message: str) -> ControllerProblem:
        layer, path = source.get(key, preset_at)
        return ControllerProblem(path, message, layer)

    if preset_name not in PRESETS:
        choices = ", ".join(PRESETS)
        return ResolvedController(None, preset_name, (
            problem("preset", f"unknown preset {preset_name!r}; choose one of {choices}"),))
    modulation = values.pop("method", None)
    alignment = values.pop("alignment", None)
    params = preset(preset_name, modulation=modulation, alignment=alignment, **values)
    if alignment is not None:  # preset() swaps a real preset for its counterpart: report that one
        preset_name = ALIGNMENT_COUNTERPART.get((preset_name, alignment), preset_name)
    problems: list[ControllerProblem] = []
    if alignment is True and not params.alignment:
        problems.append(problem("alignment", f"alignment is on but preset {preset_name!r} has "
                                             "beta = 0; set beta (the alignment weight) too"))
    if alignment is False and params.alignment:
        problems.append(problem("beta", f"beta = {params.beta:g} contradicts alignment: false"))
    for names, message in method_param_problems(params):
        # Attribute to the involved key set in the most specific layer; else to the preset.
        keyed = [n for n in names if n in source]
        key = max(keyed, key=lambda n: source[n][0]) if keyed else names[0]
        if key not in source:
            message += f" (from preset {preset_name!r})"
        problems.append(problem(key, message))
    return ResolvedController(params, preset_name, tuple(problems))
