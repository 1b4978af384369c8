"""Fixtures the cflib integration tests share (used by name: ``pytestmark`` in each module)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import cflib.crtp
import pytest


def _other_threads() -> set[threading.Thread]:
    # cflib's per-dongle "Shared Radio" thread lives as long as the process (cflib's design).
    return {t for t in threading.enumerate()
            if t is not threading.main_thread() and t.name != "Shared Radio"}


@pytest.fixture
def no_leftover_threads() -> Iterator[None]:
    """Fails the test if a thread it started (ours or cflib's) is still running 3 s after it."""
    before = _other_threads()
    yield
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and _other_threads() - before:
        time.sleep(0.02)
    left = _other_threads() - before
    assert not left, f"threads left running: {sorted(t.name for t in left)}"


@pytest.fixture(scope="module")
def cflib_drivers() -> None:
    """cflib's link drivers (radio, udp, …) registered, as a cflib program does first."""
    cflib.crtp.init_drivers()
