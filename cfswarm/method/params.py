"""Constants of the collective foraging method and the named presets.

Symbols follow ``docs/method.md`` (ε, D_p, D_a, α, β, γ, K1, K2, ω_max, u_c, U_max, k_rep, L_0, D_r,
σ, P_u, E_u). Lengths in metres, speeds in m/s, angles in radians, times in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Literal, TypeGuard

Modulation = Literal["flock", "dm", "sm"]
Prefer = Literal["low", "high"]
SpeedModulationTarget = Literal["u", "u_c", "u_max"]

MODULATIONS: tuple[Modulation, ...] = ("flock", "dm", "sm")


def is_modulation(name: str) -> TypeGuard[Modulation]:
    """True when ``name`` is one of :data:`MODULATIONS`."""
    return name in MODULATIONS


@dataclass(frozen=True)
class MethodParams:
    """Every constant one controller needs. Immutable; derive variants with :meth:`with_`."""

    modulation: Modulation = "dm"
    """``flock``: no modulation; ``dm``: desired-distance modulation; ``sm``: speed modulation."""
    epsilon: float = 12.0
    """ε, strength of proximal control."""
    proximal_range_m: float = 2.0
    """D_p: neighbours within this distance enter proximal control."""
    alignment_range_m: float = 2.0
    """D_a: neighbours within this distance enter heading alignment."""
    alpha: float = 1.0
    """α, weight of the proximal vector p."""
    beta: float = 0.0
    """β, weight of the heading-alignment vector h (0 = alignment off)."""
    gamma: float = 1.0
    """γ, weight of the boundary-avoidance vector r."""
    k1: float = 0.3
    """K1, linear gain (m/s per unit of force)."""
    k2: float = 0.1
    """K2, angular gain (rad/s per unit of force)."""
    omega_max_rad_s: float = math.pi / 4
    """ω_max, clamp of the turn rate."""
    u_c_m_s: float = 0.05
    """u_c, constant forward speed bias."""
    u_max_m_s: float = 0.15
    """U_max, clamp of the forward speed."""
    k_rep: float = 50.0
    """k_rep, strength of boundary avoidance."""
    l0_m: float = 0.5
    """L_0, distance at which the wall term changes sign."""
    boundary_range_m: float = 0.5
    """D_r, walls closer than this are avoided."""
    sigma_flock_m: float = 0.4
    """σ when desired-distance modulation is off (equilibrium distance √2·σ)."""
    sigma_min_m: float = 0.5
    """σ at the most undesired spot under DM."""
    sigma_max_m: float = 0.8
    """σ at the most desired spot under DM."""
    sm_strength: float = 0.95
    """P_u, how much SM slows a drone at the most desired spot (0..1)."""
    sm_exponent: float = 2.0
    """E_u, shape of SM: factor = 1 − P_u·(1 − b)^E_u."""
    sm_target: SpeedModulationTarget = "u_max"
    """What SM scales: the commanded speed ``u``, the bias ``u_c`` or the clamp ``u_max``.

    The defaults (clamp U_max, P_u 0.95, E_u 2) come from docs/sm-study.md: scaling u itself
    did not steer the flock at all."""
    rate_hz: float = 20.0
    """Control rate; dt = 1 / rate_hz."""

    @property
    def alignment(self) -> bool:
        """True when heading alignment contributes (β > 0)."""
        return self.beta > 0.0

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def sensing_range_m(self) -> float:
        """Neighbours within this range are in a drone's local view."""
        return max(self.proximal_range_m, self.alignment_range_m if self.alignment else 0.0)

    def with_(self, **changes: Any) -> MethodParams:
        """A copy with ``changes`` applied (unknown names raise ``TypeError``)."""
        return replace(self, **changes)


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(MethodParams))

# The author's real-Crazyflie constants (method.md, "Constants"): dm_real.py and dmha_real.py.
PRESETS: dict[str, MethodParams] = {
    "real-dm": MethodParams(
        epsilon=12.0, proximal_range_m=2.0, alignment_range_m=2.0,
        alpha=1.0, beta=0.0, gamma=1.0,
        k1=0.3, k2=0.1, omega_max_rad_s=math.pi / 4,
        u_c_m_s=0.05, u_max_m_s=0.15,
        k_rep=50.0, l0_m=0.5, boundary_range_m=0.5,
    ),
    "real-dm-alignment": MethodParams(
        epsilon=12.0, proximal_range_m=2.0, alignment_range_m=2.0,
        alpha=1.0, beta=2.0, gamma=1.0,
        k1=0.04, k2=0.6, omega_max_rad_s=math.pi / 2,
        u_c_m_s=0.05, u_max_m_s=0.15,
        k_rep=50.0, l0_m=0.5, boundary_range_m=0.5,
    ),
}
"""Named constant sets. The two real presets were tuned together with and without alignment."""

# With alignment switched on or off, the real presets swap for each other, because their motion
# gains (K1, K2, ω_max) were tuned by the author for that case.
ALIGNMENT_COUNTERPART: dict[tuple[str, bool], str] = {
    ("real-dm", True): "real-dm-alignment",
    ("real-dm-alignment", False): "real-dm",
}


def preset(name: str, *, modulation: Modulation | None = None,
           alignment: bool | None = None, **overrides: Any) -> MethodParams:
    """The preset ``name``, switched to ``alignment`` if given, then ``modulation`` and overrides.

    Raises ``KeyError`` for an unknown preset name.
    """
    if alignment is not None:
        name = ALIGNMENT_COUNTERPART.get((name, alignment), name)
    params = PRESETS[name]
    if alignment is False and params.beta > 0:
        params = params.with_(beta=0.0)
    if modulation is not None:
        params = params.with_(modulation=modulation)
    return params.with_(**overrides) if overrides else params


def alignment_preset_name(preset_name: str, alignment: bool) -> str:
    """The preset a switch of alignment to ``alignment`` lands on (itself if it has no twin)."""
    return ALIGNMENT_COUNTERPART.get((preset_name, alignment), preset_name)


def with_alignment(params: MethodParams, preset_name: str, alignment: bool) -> MethodParams:
    """``params`` (resolved from ``preset_name`` plus overrides) with alignment switched on or off.

    The real presets swap for their counterpart (their motion gains were tuned for that case);
    every value the user had overridden against ``preset_name`` is kept, except β, which the
    switch decides. Raises ``ValueError`` when alignment is asked of a preset with no β.
    """
    if params.alignment == alignment:
        return params
    source = PRESETS[preset_name]
    overrides = {name: getattr(params, name) for name in PARAM_NAMES
                 if name != "beta" and getattr(params, name) != getattr(source, name)}
    target = PRESETS[alignment_preset_name(preset_name, alignment)]
    if not alignment:
        target = target.with_(beta=0.0)
    elif target.beta <= 0.0:
        raise ValueError(f"preset {preset_name!r} has no alignment gain β; set controller.beta")
    return target.with_(**overrides)
