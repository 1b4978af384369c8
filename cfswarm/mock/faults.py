"""Faults a test or a dry run can inject into one emulated drone (``MockRadio.inject``).

Radio faults act on the link (the world), drone faults on the vehicle. Durations in seconds of
the world's clock; ``None`` means until further notice.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PowerOff:
    """The drone switches off: no more ACKs, so cflib itself declares the link lost."""


@dataclass(frozen=True)
class LinkLoss:
    """No radio frame reaches or leaves the drone for ``duration_s``."""

    duration_s: float


@dataclass(frozen=True)
class PacketLoss:
    """Each radio frame (uplink or ACK) is lost with probability ``ratio`` (0..1), seeded, for
    ``duration_s`` (None: until a new ``PacketLoss``, e.g. ``PacketLoss(0.0)``, replaces it)."""

    ratio: float
    duration_s: float | None = None


@dataclass(frozen=True)
class Latency:
    """Packets take ``seconds`` longer in each direction."""

    seconds: float


@dataclass(frozen=True)
class BatterySag:
    """The battery voltage drops by ``volts`` (an old or cold battery)."""

    volts: float


@dataclass(frozen=True)
class ExtposLoss:
    """External positions stop reaching the estimator (mocap lost) for ``duration_s``."""

    duration_s: float | None = None


@dataclass(frozen=True)
class Tumble:
    """The drone flips over (the supervisor's tumble check then reacts as the firmware does)."""


Fault = PowerOff | LinkLoss | PacketLoss | Latency | BatterySag | ExtposLoss | Tumble
"""Every fault ``MockRadio.inject`` accepts."""
