"""The controller processes: one OS process per drone, stepped together at the control rate.

:class:`ControllerPool` starts one process per drone (fork server or spawn, never a plain fork
of the threaded station) running :func:`~cfswarm.station.controller_worker.run_controller`,
hands each its :class:`~cfswarm.method.localview.LocalView` every control step over its own
pipe, and collects the setpoints until a deadline. What each drone gets (its status):

``ok``         the setpoint its controller computed from this step's view.
``late``       no answer by the deadline: the last setpoint its controller computed in time
               (a hover setpoint, zero velocity, before the first one). A late answer that
               arrives later is discarded by its step number, never applied to another step.
``failed``     the method raised on this view (the message is in ``error``); held as ``late``.
``held``       no view this step (the drone is not tracked): hover, the controller is not asked.
``restarting`` its process died, or missed ``misses_before_restart`` deadlines in a row, and
               is being restarted with its last known heading: hover until it is ready.
``dead``       a restarted process failed again (or did not start): no setpoint, the drone
               must land (the fly loop's job).

Headings reach the neighbours only through the caller: it passes :meth:`StepResult.headings` to
the pose bridge's ``share_heading``, and the next views carry them. Latencies are measured on the
machine's monotonic clock (the processes are real); ``now_ns`` only stamps the result.
"""

from __future__ import annotations

import enum
import math
import multiprocessing
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.context import SpawnContext
from multiprocessing.process import BaseProcess
from types import TracebackType
from typing import Protocol

from cfswarm.errors import ControllerError
from cfswarm.method.localview import LocalView, Setpoint
from cfswarm.method.modulation import FieldScale
from cfswarm.method.params import MethodParams
from cfswarm.station import controller_worker as wire


class ControllerSpec(Protocol):
    """What the pool needs of a drone (a :class:`~cfswarm.config.fleet.DroneConfig` fits)."""

    @property
    def name(self) -> str: ...

    @property
    def controller(self) -> MethodParams: ...


class ControllerStatus(enum.Enum):
    OK = "ok"
    LATE = "late"
    FAILED = "failed"
    HELD = "held"
    RESTARTING = "restarting"
    DEAD = "dead"


@dataclass(frozen=True)
class DroneStep:
    """One drone's outcome of one control step."""

    drone: str
    status: ControllerStatus
    setpoint: Setpoint | None
    """What to fly this step; None only when the controller is dead (land)."""
    heading_rad: float
    """The controller's newest known heading: the one to share with the neighbours."""
    latency_s: float | None
    """From the start of the step to this drone's answer; None when it did not answer."""
    restarts: int
    error: str | None = None


@dataclass(frozen=True)
class StepResult:
    """Every drone's outcome of one control step, fleet order."""

    step: int
    now_ns: int
    drones: tuple[DroneStep, ...]
    round_trip_s: float
    """From the call of :meth:`ControllerPool.step` to its return."""

    def __getitem__(self, drone: str) -> DroneStep:
        for d in self.drones:
            if d.drone == drone:
                return d
        raise KeyError(drone)

    def headings(self) -> dict[str, float]:
        """Heading per drone whose controller is not dead (for ``PoseBridge.share_heading``)."""
        dead = ControllerStatus.DEAD
        return {d.drone: d.heading_rad for d in self.drones if d.status is not dead}

    def dead(self) -> tuple[str, ...]:
        return tuple(d.drone for d in self.drones if d.status is ControllerStatus.DEAD)


@dataclass(frozen=True)
class ControllerStats:
    """Counters of one drone's controller (a snapshot)."""

    drone: str
    state: str
    """``starting``, ``running``, ``restarting``, ``dead`` or (after close) ``stopped``."""
    pid: int | None
    restarts: int
    late_steps: int
    discarded_answers: int
    """Answers that came after their step's deadline (dropped by step number)."""
    reason: str | None
    """Why the controller was last restarted or declared dead."""


def hover(heading_rad: float) -> Setpoint:
    """Zero velocity at ``heading_rad``: what a drone with nothing to fly holds."""
    zero = (0.0, 0.0)
    return Setpoint(velocity_m_s=zero, heading_rad=heading_rad, speed_m_s=0.0,
                    turn_rate_rad_s=0.0, sigma_m=0.0, proximal=zero, alignment=zero,
                    boundary=zero, total=zero, own_value=0.0)


class _Slot:
    """One drone's controller process and what the pool remembers of it."""

    def __init__(self, name: str, params: MethodParams, heading_rad: float) -> None:
        self.name = name
        self.params = params
        self.heading_rad = heading_rad
        self.proc: BaseProcess | None = None
        self.conn: Connection | None = None
        self.pid: int | None = None
        self.state = "starting"
        self.started_ns = 0
        self.misses = 0
        self.restarts = 0
        self.late_steps = 0
        self.discarded = 0
        self.last_setpoint: Setpoint | None = None
        self.reason: str | None = None


class ControllerPool:
    """One controller process per drone; :meth:`step` runs one control step through all of them.

    ``start_method``: ``forkserver`` where the platform has it, else ``spawn`` (see
    :func:`default_start_method`); ``fork`` works but is unsafe once the station runs threads.
    ``deadline_s``: how long a step waits for answers (default 20 ms, 40 % of a 20 Hz period).
    ``misses_before_restart``: late steps in a row after which a process counts as hung.
    ``max_restarts``: restarts per drone before it is declared dead. ``start_timeout_s``: bound
    on the start (all processes start in parallel) and on each restart. ``stop_timeout_s``:
    bound on a polite stop in :meth:`close` before processes are terminated.
    Raises :class:`ControllerError` if any process does not report ready in time.
    """

    def __init__(self, drones: Sequence[ControllerSpec], scale: FieldScale, *,
                 initial_headings: Mapping[str, float], deadline_s: float = 0.020,
                 misses_before_restart: int = 10, max_restarts: int = 1,
                 start_timeout_s: float = 30.0, stop_timeout_s: float = 1.0,
                 start_method: str | None = None) -> None:
        names = [d.name for d in drones]
        if len(set(names)) != len(names):
            raise ValueError(f"controller pool: drone names repeat: {names}")
        missing = [n for n in names if n not in initial_headings]
        if missing:
            raise ValueError(f"controller pool: no initial heading for {', '.join(missing)}")
        if not deadline_s > 0 or misses_before_restart < 1 or max_restarts < 0:
            raise ValueError("controller pool: deadline_s must be > 0, misses_before_restart "
                             ">= 1, max_restarts >= 0")
        for n in names:
            if not math.isfinite(initial_headings[n]):
                raise ValueError(f"controller pool: initial heading of {n} is not finite")
        self.deadline_s = deadline_s
        self.misses_before_restart = misses_before_restart
        self.max_restarts = max_restarts
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self._scale = scale
        if start_method is None:
            start_method = default_start_method()
        self._ctx: SpawnContext = multiprocessing.get_context(start_method)  # type: ignore[assignment]
        if start_method == "forkserver":
            # The server imports the method once; each controller is then a fork of it.
            self._ctx.set_forkserver_preload([wire.__name__])
        self._slots = [_Slot(d.name, d.controller, float(initial_headings[d.name]))
                       for d in drones]
        self._by_name = {s.name: s for s in self._slots}
        self._step = 0
        self._closed = False
        self._orphans: list[BaseProcess] = []
        try:
            with _single_threaded_numpy():
                for slot in self._slots:
                    self._launch(slot)
            self._await_start()
        except BaseException:
            self.close()
            raise

    # --- the control step -------------------------------------------------------------------

    def step(self, views: Mapping[str, LocalView | None], now_ns: int, *,
             deadline_s: float | None = None) -> StepResult:
        """Send each drone its view, collect the setpoints until the deadline (see the module).

        ``views`` by drone name; a drone missing from it, or mapped to None, holds.
        """
        unknown = [n for n in views if n not in self._by_name]
        if unknown:
            raise ValueError(f"controller pool: no controller for {', '.join(map(str, unknown))}")
        if self._closed:
            raise RuntimeError("controller pool is closed")
        t0 = time.monotonic_ns()
        self._step += 1
        n = self._step
        self._poll_restarts()
        outcome: dict[str, DroneStep] = {}
        waiting: dict[Connection, _Slot] = {}
        for slot in self._slots:
            view = views.get(slot.name)
            if slot.state != "running":
                outcome[slot.name] = self._not_running(slot)
            elif view is None:
                outcome[slot.name] = self._outcome(slot, ControllerStatus.HELD,
                                                   hover(slot.heading_rad))
            elif self._send(slot, wire.encode_view(n, view)):
                assert slot.conn is not None
                waiting[slot.conn] = slot
            else:
                outcome[slot.name] = self._not_running(slot)
        self._collect(n, t0, deadline_s if deadline_s is not None else self.deadline_s,
                      waiting, outcome)
        result = tuple(outcome[s.name] for s in self._slots)
        return StepResult(step=n, now_ns=now_ns, drones=result,
                          round_trip_s=(time.monotonic_ns() - t0) * 1e-9)

    def _collect(self, n: int, t0: int, deadline_s: float, waiting: dict[Connection, _Slot],
                 outcome: dict[str, DroneStep]) -> None:
        end_ns = t0 + round(deadline_s * 1e9)
        # The handles of the processes asked this step (a restart replaces a slot's handles).
        sentinels = {s.proc.sentinel: s for s in waiting.values() if s.proc is not None}
        pending = dict(waiting)
        while pending:
            remaining_s = (end_ns - time.monotonic_ns()) * 1e-9
            if remaining_s <= 0:
                break
            handles: list[Connection | int] = [*pending]
            handles += [k for k, s in sentinels.items() if s in pending.values()]
            settled: set[_Slot] = set()
            for obj in wait(handles, remaining_s):
                slot = (pending.get(obj) if isinstance(obj, Connection)
                        else sentinels.get(obj) if isinstance(obj, int) else None)
                if slot is None or slot in settled:
                    continue
                got = self._read_answers(slot, n, t0)
                if got is None and slot.proc is not None and slot.proc.exitcode is not None:
                    self._fail(slot)
                    got = self._not_running(slot)
                if got is not None:
                    settled.add(slot)
                    outcome[slot.name] = got
            pending = {c: s for c, s in pending.items() if s not in settled}
        for slot in pending.values():
            slot.misses += 1
            slot.late_steps += 1
            if slot.misses >= self.misses_before_restart:
                self._fail(slot, f"missed {slot.misses} deadlines in a row")
                outcome[slot.name] = self._not_running(slot)
            else:
                outcome[slot.name] = self._outcome(slot, ControllerStatus.LATE, self._held(slot))

    def _read_answers(self, slot: _Slot, n: int, t0: int) -> DroneStep | None:
        """Read what ``slot`` has sent; its outcome if step ``n``'s answer is among it."""
        conn = slot.conn
        assert conn is not None
        try:
            while conn.poll():
                data = conn.recv_bytes()
                kind = wire.reply_kind(data)
                if kind == wire.ANSWER:
                    step, sp = wire.decode_answer(data)
                    slot.heading_rad = sp.heading_rad  # the controller's heading, even if late
                    if step != n:
                        slot.discarded += 1
                        continue
                    slot.misses = 0
                    slot.last_setpoint = sp
                    latency = (time.monotonic_ns() - t0) * 1e-9
                    return self._outcome(slot, ControllerStatus.OK, sp, latency)
                if kind == wire.ERROR:
                    step, message = wire.decode_error(data)
                    if step != n:
                        slot.discarded += 1
                        continue
                    slot.misses += 1
                    slot.late_steps += 1
                    return self._outcome(slot, ControllerStatus.FAILED, self._held(slot),
                                         (time.monotonic_ns() - t0) * 1e-9, message)
                slot.discarded += 1
        except (EOFError, OSError):
            self._fail(slot)  # the process is gone: the pipe reached its end
            return self._not_running(slot)
        except wire.WireError as exc:
            self._fail(slot, f"sent a malformed message ({exc})")
            return self._not_running(slot)
        return None

    # --- fault injection (dry runs and tests) -------------------------------------------------

    def crash(self, drone: str) -> None:
        """Tell ``drone``'s controller process to exit at once (as a crash would)."""
        self._send(self._by_name[drone], wire.encode_control(wire.CRASH), fail=False)

    def hang(self, drone: str, seconds: float = math.inf) -> None:
        """Tell ``drone``'s controller to stop answering for ``seconds`` (inf: until killed)."""
        if not seconds >= 0.0:
            raise ValueError(f"{drone}: hang seconds must be >= 0, got {seconds}")
        self._send(self._by_name[drone], wire.encode_control(wire.HANG, seconds), fail=False)

    # --- state ----------------------------------------------------------------------------

    @property
    def drones(self) -> tuple[str, ...]:
        return tuple(s.name for s in self._slots)

    def pids(self) -> dict[str, int | None]:
        """The current process id per drone (None while none is running)."""
        return {s.name: s.pid for s in self._slots}

    def stats(self) -> list[ControllerStats]:
        return [ControllerStats(drone=s.name, state=s.state, pid=s.pid, restarts=s.restarts,
                                late_steps=s.late_steps, discarded_answers=s.discarded,
                                reason=s.reason) for s in self._slots]

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until no controller is restarting (at most ``timeout_s``); True if none is."""
        end_ns = time.monotonic_ns() + round(timeout_s * 1e9)
        while True:
            self._poll_restarts()
            pending = [s for s in self._slots if s.state == "restarting"]
            remaining_s = (end_ns - time.monotonic_ns()) * 1e-9
            if not pending or remaining_s <= 0:
                return not pending
            handles: list[Connection | int] = []
            for s in pending:
                assert s.conn is not None and s.proc is not None
                handles += [s.conn, s.proc.sentinel]
            wait(handles, min(remaining_s, self.start_timeout_s))

    # --- life cycle ---------------------------------------------------------------------------

    def close(self) -> None:
        """Stop every controller: STOP, then terminate, then kill, each bounded; join all."""
        if self._closed:
            return
        self._closed = True
        for slot in self._slots:
            self._send(slot, wire.encode_control(wire.STOP), fail=False)
        procs = [s.proc for s in self._slots if s.proc is not None] + self._orphans
        _join_all(procs, self.stop_timeout_s)
        for proc in procs:
            if proc.exitcode is None:
                proc.terminate()
        _join_all(procs, self.stop_timeout_s)
        for proc in procs:
            if proc.exitcode is None:
                proc.kill()
        _join_all(procs, self.stop_timeout_s)
        for slot in self._slots:
            self._release(slot)
            if slot.state != "dead":
                slot.state = "stopped"
        for proc in self._orphans:
            if proc.exitcode is not None:
                proc.close()

    def __enter__(self) -> ControllerPool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # --- internals ----------------------------------------------------------------------------

    def _launch(self, slot: _Slot) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=wire.run_controller, name=f"cfswarm-ctl-{slot.name}",
                                 args=(slot.params, self._scale, slot.heading_rad, child),
                                 daemon=True)
        try:
            proc.start()
        finally:
            child.close()
        slot.proc, slot.conn, slot.pid = proc, parent, None
        slot.started_ns = time.monotonic_ns()
        slot.misses = 0

    def _await_start(self) -> None:
        end_ns = time.monotonic_ns() + round(self.start_timeout_s * 1e9)
        while True:
            for slot in self._slots:
                if slot.state == "starting":
                    self._check_ready(slot)
            pending = [s for s in self._slots if s.state == "starting"]
            failed = [s for s in self._slots if s.state == "dead"]
            remaining_s = (end_ns - time.monotonic_ns()) * 1e-9
            if failed or (pending and remaining_s <= 0):
                why = "; ".join(f"{s.name}: {s.reason or 'not ready'}"
                                for s in failed + pending)
                raise ControllerError(
                    f"controller processes did not start within {self.start_timeout_s:g} s "
                    f"({why})")
            if not pending:
                return
            handles: list[Connection | int] = []
            for s in pending:
                assert s.conn is not None and s.proc is not None
                handles += [s.conn, s.proc.sentinel]
            wait(handles, remaining_s)

    def _check_ready(self, slot: _Slot) -> None:
        """Move a starting/restarting slot on if its READY came, it died or it timed out."""
        assert slot.conn is not None and slot.proc is not None
        try:
            if slot.conn.poll():
                slot.pid = wire.decode_ready(slot.conn.recv_bytes())
                slot.state = "running"
                return
        except (EOFError, OSError, wire.WireError) as exc:
            slot.reason = f"no READY ({type(exc).__name__}: {exc})"
        if slot.proc.exitcode is not None:
            slot.reason = f"exited with status {slot.proc.exitcode} before it was ready"
        elif time.monotonic_ns() - slot.started_ns > self.start_timeout_s * 1e9:
            slot.reason = f"not ready within {self.start_timeout_s:g} s"
        else:
            return
        self._kill(slot)
        slot.state = "dead"

    def _poll_restarts(self) -> None:
        for slot in self._slots:
            if slot.state == "restarting":
                self._check_ready(slot)

    def _fail(self, slot: _Slot, reason: str | None = None) -> None:
        """The running process of ``slot`` failed: restart it once, or declare it dead.

        Without a ``reason``, the process exited on its own: the reason is its exit status.
        """
        status = self._kill(slot)
        slot.reason = reason if reason is not None else f"exited with status {status}"
        if slot.restarts >= self.max_restarts:
            slot.state = "dead"
            return
        slot.restarts += 1
        slot.state = "restarting"
        # No _single_threaded_numpy here: the flight's threads run now, and setenv is not
        # thread-safe. A fork server already has it; a spawned child may get idle BLAS threads.
        self._launch(slot)

    def _send(self, slot: _Slot, data: bytes, *, fail: bool = True) -> bool:
        if slot.conn is None or slot.state not in ("running", "restarting", "starting"):
            return False
        try:
            slot.conn.send_bytes(data)
            return True
        except OSError as exc:  # BrokenPipeError: the process is gone
            if fail:
                self._fail(slot, f"pipe broken ({type(exc).__name__})")
            return False

    def _kill(self, slot: _Slot) -> int | None:
        """Kill ``slot``'s process if it still runs, reap it; its exit status."""
        if slot.proc is not None and slot.proc.exitcode is None:
            slot.proc.kill()
        return self._release(slot)

    def _release(self, slot: _Slot) -> int | None:
        status = None
        if slot.proc is not None:
            slot.proc.join(self.stop_timeout_s)
            status = slot.proc.exitcode
            if status is not None:
                slot.proc.close()
            else:
                self._orphans.append(slot.proc)  # reaped in close()
        if slot.conn is not None:
            slot.conn.close()
        slot.proc, slot.conn, slot.pid = None, None, None
        return status

    def _held(self, slot: _Slot) -> Setpoint:
        return slot.last_setpoint if slot.last_setpoint is not None else hover(slot.heading_rad)

    def _not_running(self, slot: _Slot) -> DroneStep:
        if slot.state == "dead":
            return self._outcome(slot, ControllerStatus.DEAD, None, error=slot.reason)
        return self._outcome(slot, ControllerStatus.RESTARTING, hover(slot.heading_rad),
                             error=slot.reason)

    @staticmethod
    def _outcome(slot: _Slot, status: ControllerStatus, sp: Setpoint | None,
                 latency_s: float | None = None, error: str | None = None) -> DroneStep:
        return DroneStep(drone=slot.name, status=status, setpoint=sp,
                         heading_rad=slot.heading_rad, latency_s=latency_s,
                         restarts=slot.restarts, error=error)


def default_start_method() -> str:
    """``forkserver`` where available, else ``spawn``.

    Both start each controller without the station's threads or state. ``spawn`` runs a fresh
    interpreter per drone, which imports numpy and cfswarm again: about 0.5 s of CPU each, so 50
    drones took 27 s to start on 2 cores. The fork server imports the method once and forks each
    controller from it (50 drones: under 2 s).
    """
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def _join_all(procs: Sequence[BaseProcess], timeout_s: float) -> None:
    """Join every process that is still running, all within ``timeout_s`` in total."""
    end = time.monotonic() + timeout_s
    for proc in procs:
        if proc.exitcode is None:
            proc.join(max(0.0, end - time.monotonic()))


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def _single_threaded_numpy() -> Iterator[None]:
    """Children inherit the environment at start: one BLAS thread each (50 processes, 2 cores)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    try:
        for k in _THREAD_VARS:
            os.environ.setdefault(k, "1")
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
