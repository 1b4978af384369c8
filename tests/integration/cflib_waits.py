"""Bounded waits for tests that drive cflib in real time: they fail, never hang."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

TIMEOUT_S = 5.0
"""Bound on one blocking cflib call (connect, TOC download, parameter round trip)."""
DELIVERY_S = 2.0
"""Bound on a packet's effect reaching the emulated drone through cflib's threads."""


def wait_until(predicate: Callable[[], bool], timeout_s: float = DELIVERY_S,
               what: str = "the condition") -> None:
    """Poll ``predicate`` (real time) until it holds; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.001)


def call_within(fn: Callable[[], T], timeout_s: float = TIMEOUT_S) -> T:
    """Run a blocking cflib call on a helper thread; fail (never hang) if it takes too long."""
    result: list[T] = []
    errors: list[BaseException] = []

    def run() -> None:
        try:
            result.append(fn())
        except BaseException as exc:  # re-raised on the test thread
            errors.append(exc)

    worker = threading.Thread(target=run, name="call_within", daemon=True)
    worker.start()
    worker.join(timeout_s)
    assert not worker.is_alive(), f"{fn} did not return within {timeout_s} s"
    if errors:
        raise errors[0]
    return result[0]
