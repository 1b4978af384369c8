"""What every firmware service shares: the malformed-packet signal and the Service shape."""

from __future__ import annotations

from typing import Protocol

from cfswarm.mock.contract import Reply


class Malformed(Exception):
    """A packet a real Crazyflie would assert on or mishandle; the router records a Violation.

    ``replies`` are still sent (what the firmware would answer despite the fault).
    """

    def __init__(self, reason: str, replies: list[Reply] | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.replies = replies or []


class Service(Protocol):
    """A firmware task that owns one CRTP port."""

    def handle(self, channel: int, data: bytes, time_ns: int) -> list[Reply]:
        """Decode one packet on this service's port; return the replies, raise Malformed."""
        ...


def expect_size(data: bytes, size: int, what: str) -> None:
    """Raise Malformed unless ``data`` is exactly ``size`` bytes."""
    if len(data) != size:
        raise Malformed(f"{what}: {len(data)} bytes, expected {size}")
