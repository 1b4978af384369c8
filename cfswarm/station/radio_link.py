"""One drone's cflib link, as a radio hub holds it: connect within a timeout, notice a loss,
reconnect, send setpoints and high-level commands, close.

The ``Crazyflie`` object lives as long as the link, across reconnections, so the position
forwarder (which holds it by drone name) keeps working after a reconnect. cflib's connection
callbacks run on its own threads: they only set flags and events here; everything that blocks
(``open_link``, ``close_link``, adding the log block) runs on the caller's thread.

Setpoints (:meth:`DroneLink.send_setpoint`) are ``(vx, vy, altitude, yaw_rate)``: m/s, m/s,
metres (absolute, arena frame), deg/s counter-clockwise. ``hover`` sends cflib's
``send_hover_setpoint``, whose vx, vy are in the drone's body frame (the arena frame while its
yaw stays 0); ``velocity`` sends ``send_velocity_world_setpoint`` (arena frame) with a climb rate
that steers the estimated altitude to the asked one.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cflib.crazyflie import Crazyflie

from cfswarm.clock import Clock
from cfswarm.config.fleet import DroneConfig
from cfswarm.station.telemetry import Telemetry, TelemetryLog

__all__ = ["ConnectOutcome", "DroneLink", "Setpoint", "SetpointMode"]

logger = logging.getLogger(__name__)

Setpoint = tuple[float, float, float, float]
"""(vx m/s, vy m/s, altitude m, yaw rate deg/s)."""
SetpointMode = Literal["hover", "velocity"]

CLIMB_GAIN_1_S = 1.0
"""Velocity mode: climb rate per metre of altitude error."""
CLIMB_MAX_M_S = 0.5
_WAIT_SLICE_S = 0.05


@dataclass(frozen=True)
class ConnectOutcome:
    """How one connection attempt went."""

    drone: str
    uri: str
    ok: bool
    reason: str | None
    """Why it failed (cflib's message, or the timeout), None when it worked."""
    protocol_version: int | None
    """The CRTP protocol version the drone reported (cflib reads no firmware version)."""
    connect_s: float
    """Wall time of the attempt."""
    log_variables: tuple[str, ...] = ()
    """The telemetry variables the drone's log TOC had."""


class DroneLink:
    """A drone's cflib ``Crazyflie``, its connection state, telemetry and counters."""

    def __init__(self, drone: DroneConfig, clock: Clock, *, cache_dir: Path | str,
                 telemetry_rate_hz: float) -> None:
        self.name = drone.name
        self.uri = drone.uri
        self.altitude_m = drone.altitude_m
        self._clock = clock
        self.cf = Crazyflie(rw_cache=str(cache_dir))
        self.telemetry = TelemetryLog(drone.name, drone.uri, clock, telemetry_rate_hz)
        self.telemetry.attach(self.cf)
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._failure: str | None = None
        self._open = False
        self._closing = False
        self.streaming = False
        """Low-level setpoints go out for this drone (False while the HL commander flies it)."""
        self.lost_count = 0
        self.last_lost_reason: str | None = None
        self.reconnect_attempts = 0
        self.reconnects = 0
        self.lost_event = threading.Event()
        """Set when cflib reports the link lost; cleared by a successful reconnect."""
        self.cf.fully_connected.add_callback(self._on_fully_connected)
        self.cf.connection_failed.add_callback(self._on_failed)
        self.cf.connection_lost.add_callback(self._on_lost)

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._open

    # -- cflib callbacks (cflib's threads: flags only) ------------------------------------------

    def _on_fully_connected(self, _uri: str) -> None:
        self._done.set()

    def _on_failed(self, _uri: str, message: str) -> None:
        with self._lock:
            self._failure = _first_line(message)
        self._done.set()

    def _on_lost(self, _uri: str, message: str) -> None:
        with self._lock:
            was_open, self._open = self._open, False
            if self._closing:
                return
            if not was_open:  # lost during the connection set-up: a failed attempt
                self._failure = f"link lost while connecting: {_first_line(message)}"
                self._done.set()
                return
            self.lost_count += 1
            self.last_lost_reason = _first_line(message)
        logger.warning("%s (%s): link lost: %s", self.name, self.uri, message)
        self.lost_event.set()

    # -- connection -----------------------------------------------------------------------------

    def connect(self, timeout_s: float, abort: threading.Event | None = None) -> ConnectOutcome:
        """Open the link and wait (at most ``timeout_s``) until the TOCs and params are in,
        then start the telemetry block. On failure the link is closed again."""
        start = time.monotonic()
        self._done.clear()
        with self._lock:
            self._failure = None
            self._closing = False
        self.cf.open_link(self.uri)
        deadline = start + timeout_s
        while not self._done.is_set():
            left = deadline - time.monotonic()
            if left <= 0 or (abort is not None and abort.is_set()):
                break
            self._done.wait(min(left, _WAIT_SLICE_S))
        with self._lock:
            failure = self._failure
        if not self._done.is_set():
            failure = ("closing" if abort is not None and abort.is_set()
                       else f"no answer within {timeout_s:g} s")
        names: tuple[str, ...] = ()
        if failure is None:
            try:
                names = self.telemetry.start_block(self.cf)
            except (KeyError, AttributeError) as exc:
                failure = f"telemetry log block refused: {exc}"
        elapsed = time.monotonic() - start
        if failure is not None:
            self._shut()
            return ConnectOutcome(self.name, self.uri, False, failure, None, elapsed)
        with self._lock:
            self._open = True
        self.lost_event.clear()
        version = self.cf.platform.get_protocol_version()
        return ConnectOutcome(self.name, self.uri, True, None,
                              version if isinstance(version, int) and version >= 0 else None,
                              elapsed, names)

    def reconnect(self, timeout_s: float, abort: threading.Event | None = None) -> bool:
        """One reconnection attempt (counted); True if the link is back."""
        with self._lock:
            self.reconnect_attempts += 1
        self._shut()
        outcome = self.connect(timeout_s, abort)
        if outcome.ok:
            with self._lock:
                self.reconnects += 1
            logger.info("%s (%s): link back after %d attempt(s)", self.name, self.uri,
                        self.reconnect_attempts)
        return outcome.ok

    def close(self) -> None:
        """Close the link (cflib's ``close_link`` may wait about 1 s for its reader thread)."""
        with self._lock:
            self._open = False
            self._closing = True
        self.streaming = False
        self._shut()

    def _shut(self) -> None:
        with self._lock:
            closing, self._closing = self._closing, True
        try:
            self.cf.close_link()
        finally:
            with self._lock:
                self._closing = closing

    # -- commands -------------------------------------------------------------------------------

    def send_setpoint(self, setpoint: Setpoint, mode: SetpointMode) -> None:
        """One low-level setpoint (see the module docstring for units and frames)."""
        vx, vy, altitude_m, yaw_rate = setpoint
        if mode == "hover":
            self.cf.commander.send_hover_setpoint(vx, vy, yaw_rate, altitude_m)
            return
        z = self.telemetry.estimate_z_m()
        vz = 0.0 if z is None else CLIMB_GAIN_1_S * (altitude_m - z)
        vz = max(-CLIMB_MAX_M_S, min(CLIMB_MAX_M_S, vz))
        self.cf.commander.send_velocity_world_setpoint(vx, vy, vz, yaw_rate)

    def snapshot(self, now_ns: int) -> Telemetry:
        with self._lock:
            return self.telemetry.snapshot(
                now_ns, connected=self._open, lost_count=self.lost_count,
                last_lost_reason=self.last_lost_reason,
                reconnect_attempts=self.reconnect_attempts, reconnects=self.reconnects)


def _first_line(message: str) -> str:
    """cflib's failure texts can carry a traceback after the first line: keep the sentence."""
    line = message.strip().splitlines()[0] if message.strip() else "unknown error"
    return line.removeprefix("Couldn't load link driver: ")
