"""Variable types on the wire: log and param type codes, sizes, and C-like value conversion.

The log and param TOCs use different codes for the same C type (cflib ``log.py`` /
``param.py``; firmware ``src/modules/interface/log.h`` and ``param.h``).
"""

from __future__ import annotations

import math
import struct

from cfswarm.mock.contract import LogType

LOG_CODES: dict[LogType, int] = {
    "uint8_t": 1, "uint16_t": 2, "uint32_t": 3, "int8_t": 4, "int16_t": 5, "int32_t": 6,
    "float": 7, "FP16": 8,
}
"""Log type code by cflib name (firmware ``log.h`` LOG_UINT8 … LOG_FP16)."""

LOG_TYPES: dict[int, LogType] = {code: name for name, code in LOG_CODES.items()}

PARAM_CODES: dict[LogType, int] = {
    "uint8_t": 0x08, "uint16_t": 0x09, "uint32_t": 0x0A, "int8_t": 0x00, "int16_t": 0x01,
    "int32_t": 0x02, "FP16": 0x05, "float": 0x06,
}
"""Param type code (low nibble of the TOC type byte) by cflib name (firmware ``param.h``)."""

SIZES: dict[LogType, int] = {
    "uint8_t": 1, "uint16_t": 2, "uint32_t": 4, "int8_t": 1, "int16_t": 2, "int32_t": 4,
    "float": 4, "FP16": 2,
}
"""Size in bytes of each type."""

_INT_FORMATS: dict[LogType, str] = {
    "uint8_t": "<B", "uint16_t": "<H", "uint32_t": "<I", "int8_t": "<b", "int16_t": "<h",
    "int32_t": "<i",
}


def is_float(ctype: LogType) -> bool:
    """True for the floating-point types (float, FP16)."""
    return ctype in ("float", "FP16")


def c_int(value: float) -> int:
    """C's float → int conversion (truncation toward zero); NaN and infinities give 0."""
    if not math.isfinite(value):
        return 0
    return int(value)


def wrap(value: int, ctype: LogType) -> int:
    """``value`` stored in an integer of type ``ctype`` (two's-complement wrap-around)."""
    bits = 8 * SIZES[ctype]
    value &= (1 << bits) - 1
    if ctype.startswith("int") and value >= 1 << (bits - 1):
        value -= 1 << bits
    return value


def to_float32(value: float) -> float:
    """``value`` rounded to an IEEE single (what a C ``float`` variable holds)."""
    try:
        return float(struct.unpack("<f", struct.pack("<f", value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


def stored(value: float, ctype: LogType) -> float:
    """``value`` as a variable of type ``ctype`` holds it (integers truncate and wrap)."""
    if is_float(ctype):
        return to_float32(value)
    return float(wrap(c_int(value), ctype))


def pack(value: float, ctype: LogType) -> bytes:
    """``value`` as ``ctype`` in little-endian bytes, converting as C would."""
    if ctype == "float":
        return struct.pack("<f", to_float32(value))
    if ctype == "FP16":
        try:
            return struct.pack("<e", value)
        except OverflowError:
            return struct.pack("<e", math.copysign(math.inf, value))
    return struct.pack(_INT_FORMATS[ctype], wrap(c_int(value), ctype))


def unpack(data: bytes, ctype: LogType) -> float:
    """The value of ``ctype`` encoded in ``data`` (exactly ``SIZES[ctype]`` bytes)."""
    if ctype == "float":
        return float(struct.unpack("<f", data)[0])
    if ctype == "FP16":
        return float(struct.unpack("<e", data)[0])
    return float(struct.unpack(_INT_FORMATS[ctype], data)[0])
