"""Strict-decoding helpers shared by the port decoders.

A decoder is given a :data:`Report` bound to the packet; it calls it with a reason for every
thing a real Crazyflie would assert on or misbehave at, and still does what the firmware does.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

Report = Callable[[str], None]
"""Records one violation for the packet being decoded."""


@dataclass(frozen=True)
class Limits:
    """Ranges outside which a setpoint is a violation (see ``VehicleOptions``)."""

    position_m: float
    speed_m_s: float
    yaw_rate_deg_s: float


def unpack(fmt: str, data: bytes, report: Report, what: str) -> tuple[object, ...] | None:
    """``struct.unpack`` of exactly ``fmt``; a size mismatch is reported and gives None.

    The firmware decoders ``ASSERT(datalen == sizeof(struct …))`` (crtp_commander_generic.c):
    a wrong size reboots a real drone.
    """
    size = struct.calcsize(fmt)
    if len(data) != size:
        report(f"{what}: {len(data)} bytes, expected {size}")
        return None
    return struct.unpack(fmt, data)


def floats(values: Sequence[object]) -> list[float]:
    """Every numeric field of an unpacked tuple as a float (bools become 0.0/1.0)."""
    return [float(v) for v in values if isinstance(v, (int, float))]


def check_finite(values: Sequence[float], report: Report, what: str) -> bool:
    """Report NaN/inf; True when all values are finite."""
    if all(math.isfinite(v) for v in values):
        return True
    report(f"{what}: non-finite value in {list(values)}")
    return False


def check_position(xyz: Sequence[float], limits: Limits, report: Report, what: str) -> None:
    x, y, z = xyz
    lim = limits.position_m
    if abs(x) > lim or abs(y) > lim or z > lim or z < -1.0:
        report(f"{what}: position {tuple(xyz)} m out of range (±{lim} m, z ≥ -1 m)")


def check_speed(v: Sequence[float], limits: Limits, report: Report, what: str) -> None:
    speed = math.sqrt(sum(c * c for c in v))
    if speed > limits.speed_m_s:
        report(f"{what}: speed {speed:.2f} m/s above {limits.speed_m_s} m/s")


def check_yaw_rate(rate_deg_s: float, limits: Limits, report: Report, what: str) -> None:
    if abs(rate_deg_s) > limits.yaw_rate_deg_s:
        report(f"{what}: yaw rate {rate_deg_s} deg/s above {limits.yaw_rate_deg_s} deg/s")


@dataclass(frozen=True)
class Decoded:
    """A decoded command for the history: its name and fields (SI units, degrees)."""

    name: str
    fields: dict[str, float] = field(default_factory=dict)


def quat_decompress(comp: int) -> tuple[float, float, float, float]:
    """``quatdecompress`` (``src/utils/interface/quatcompress.h``): (qx, qy, qz, qw)."""
    small_max = 1.0 / math.sqrt(2.0)
    mask = (1 << 9) - 1
    i_largest = comp >> 30
    q = [0.0, 0.0, 0.0, 0.0]
    sum_squares = 0.0
    for i in range(3, -1, -1):
        if i != i_largest:
            mag = comp & mask
            negbit = (comp >> 9) & 0x1
            comp >>= 10
            q[i] = small_max * mag / mask * (-1.0 if negbit else 1.0)
            sum_squares += q[i] * q[i]
    q[i_largest] = math.sqrt(max(0.0, 1.0 - sum_squares))
    return q[0], q[1], q[2], q[3]


def yaw_deg_from_quat(q: tuple[float, float, float, float]) -> float:
    """Yaw (deg, CCW about z) of a unit quaternion (qx, qy, qz, qw)."""
    qx, qy, qz, qw = q
    return math.degrees(math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))
