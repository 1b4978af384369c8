"""The child side of the controller processes, and the bytes they exchange with the station.

Each drone's controller runs in its own OS process (started with ``spawn``) through
:func:`run_controller`. The process is given only the method's constants, the field's value range
and its initial heading; after that it learns nothing but one local view per control step.

Wire format (little-endian, over one ``multiprocessing`` pipe per drone; one message per
``send_bytes``):

station → controller
    ``STEP``   header ``<BqII`` (kind, step, k neighbours, w walls), then float64: own value,
               heading, k × (dx, dy) offsets, k neighbour headings, w wall distances,
               w × (nx, ny) wall normals: exactly the six fields of a LocalView, nothing else.
    ``STOP``   header only: exit cleanly.
    ``CRASH``  header only: exit at once with :data:`CRASH_EXIT_CODE` (fault injection).
    ``HANG``   header + one float64: stop answering for that many seconds (inf: for ever).

controller → station
    ``READY``  ``<Bq`` (kind, pid).
    ``ANSWER`` ``<Bq15d`` (kind, step, the 15 numbers of a Setpoint in field order).
    ``ERROR``  ``<Bq`` (kind, step) + a UTF-8 message: the method raised on that step's view.
"""

from __future__ import annotations

import os
import signal
import struct
import threading
import time
from multiprocessing.connection import Connection

import numpy as np

from cfswarm.method.agent import AgentController
from cfswarm.method.localview import LocalView, Setpoint
from cfswarm.method.modulation import FieldScale
from cfswarm.method.params import MethodParams

STEP, STOP, CRASH, HANG = 1, 2, 3, 4
READY, ANSWER, ERROR = 11, 12, 13
CRASH_EXIT_CODE = 70
"""Exit status of a controller told to crash (so a test can tell it from a real failure)."""

_REQUEST = struct.Struct("<BqII")
_SECONDS = struct.Struct("<d")
_READY = struct.Struct("<Bq")
_ANSWER = struct.Struct("<Bq15d")
_ERROR = struct.Struct("<Bq")
_F8 = np.dtype("<f8")


class WireError(ValueError):
    """A message that does not decode (wrong kind, length or shape)."""


# --- station → controller ---------------------------------------------------------------------

def encode_view(step: int, view: LocalView) -> bytes:
    """The STEP message for ``view`` at control step ``step``."""
    k = view.neighbour_count
    w = len(view.wall_distances_m)
    body = np.concatenate((
        (view.own_value, view.heading_rad), view.neighbour_offsets_m.ravel(),
        view.neighbour_headings_rad, view.wall_distances_m, view.wall_normals.ravel()))
    return _REQUEST.pack(STEP, step, k, w) + body.astype(_F8, copy=False).tobytes()


def encode_control(kind: int, seconds: float = 0.0) -> bytes:
    """A STOP, CRASH or HANG message (``seconds`` only for HANG)."""
    if kind == HANG:
        return _REQUEST.pack(HANG, 0, 0, 0) + _SECONDS.pack(seconds)
    if kind not in (STOP, CRASH):
        raise ValueError(f"not a control message kind: {kind}")
    return _REQUEST.pack(kind, 0, 0, 0)


def decode_view(data: bytes, heading_rad: float | None = None) -> tuple[int, LocalView]:
    """(step, view) from a STEP message; ``heading_rad`` replaces the view's heading if given."""
    if len(data) < _REQUEST.size:
        raise WireError(f"STEP message of {len(data)} bytes is shorter than its header")
    kind, step, k, w = _REQUEST.unpack_from(data)
    if kind != STEP:
        raise WireError(f"expected a STEP message, got kind {kind}")
    count = 2 + 3 * k + 3 * w
    if len(data) != _REQUEST.size + count * _F8.itemsize:
        raise WireError(f"STEP message of {len(data)} bytes does not hold {k} neighbours "
                        f"and {w} walls")
    v = np.frombuffer(data, dtype=_F8, offset=_REQUEST.size)
    a = 2
    offsets = v[a:a + 2 * k].reshape(k, 2)
    a += 2 * k
    headings = v[a:a + k]
    a += k
    distances = v[a:a + w]
    a += w
    normals = v[a:a + 2 * w].reshape(w, 2)
    own_heading = float(v[1]) if heading_rad is None else heading_rad
    return step, LocalView(float(v[0]), own_heading, offsets, headings, distances, normals)


def decode_seconds(data: bytes) -> float:
    """The duration of a HANG message."""
    if len(data) != _REQUEST.size + _SECONDS.size:
        raise WireError(f"HANG message of {len(data)} bytes")
    return float(_SECONDS.unpack_from(data, _REQUEST.size)[0])


# --- controller → station ---------------------------------------------------------------------

def encode_ready(pid: int) -> bytes:
    return _READY.pack(READY, pid)


def encode_answer(step: int, sp: Setpoint) -> bytes:
    """The ANSWER message: every field of ``sp``, for control step ``step``."""
    return _ANSWER.pack(ANSWER, step, *sp.velocity_m_s, sp.heading_rad, sp.speed_m_s,
                        sp.turn_rate_rad_s, sp.sigma_m, *sp.proximal, *sp.alignment,
                        *sp.boundary, *sp.total, sp.own_value)


def encode_error(step: int, message: str) -> bytes:
    return _ERROR.pack(ERROR, step) + message.encode("utf-8", "replace")


def reply_kind(data: bytes) -> int:
    """The kind of a controller → station message."""
    if len(data) < _READY.size:
        raise WireError(f"reply of {len(data)} bytes is shorter than its header")
    return data[0]


def decode_ready(data: bytes) -> int:
    """The pid a READY message reports."""
    if len(data) != _READY.size or data[0] != READY:
        raise WireError("malformed READY message")
    return int(_READY.unpack(data)[1])


def decode_answer(data: bytes) -> tuple[int, Setpoint]:
    """(step, setpoint) from an ANSWER message."""
    if len(data) != _ANSWER.size or data[0] != ANSWER:
        raise WireError(f"malformed ANSWER message ({len(data)} bytes)")
    _, step, vx, vy, heading, speed, turn, sigma, px, py, hx, hy, rx, ry, fx, fy, g = (
        _ANSWER.unpack(data))
    return step, Setpoint(velocity_m_s=(vx, vy), heading_rad=heading, speed_m_s=speed,
                          turn_rate_rad_s=turn, sigma_m=sigma, proximal=(px, py),
                          alignment=(hx, hy), boundary=(rx, ry), total=(fx, fy), own_value=g)


def decode_error(data: bytes) -> tuple[int, str]:
    if len(data) < _ERROR.size or data[0] != ERROR:
        raise WireError("malformed ERROR message")
    return int(_ERROR.unpack_from(data)[1]), data[_ERROR.size:].decode("utf-8", "replace")


# --- the child process ------------------------------------------------------------------------

def run_controller(params: MethodParams, scale: FieldScale, heading_rad: float,
                   conn: Connection) -> None:
    """The controller process's whole life: answer each STEP until STOP or the station goes.

    Locality by construction: these four arguments and the STEP messages are everything the
    process ever receives. The controller keeps its own heading; the heading inside a view (the
    one the station last shared for it) is ignored, so a lost answer cannot make it jump.
    """
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C reaches the whole process group; the station decides when controllers stop.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    controller = AgentController(params, scale, heading_rad)
    conn.send_bytes(encode_ready(os.getpid()))
    try:
        while True:
            try:
                data = conn.recv_bytes()
            except (EOFError, OSError):
                return  # the station is gone
            kind = data[0] if data else 0
            if kind == STEP:
                _answer(controller, data, conn)
            elif kind == STOP:
                return
            elif kind == CRASH:
                os._exit(CRASH_EXIT_CODE)
            elif kind == HANG:
                _hang(decode_seconds(data))
    finally:
        conn.close()


def _answer(controller: AgentController, data: bytes, conn: Connection) -> None:
    step = -1
    try:
        step, view = decode_view(data, controller.heading_rad)
        reply = encode_answer(step, controller.step(view))
    except Exception as exc:  # the station gets one line, the controller lives on
        reply = encode_error(step, f"{type(exc).__name__}: {exc}")
    conn.send_bytes(reply)


def _hang(seconds: float) -> None:
    """Answer nothing for ``seconds`` (inf: until killed), but never outlive the station."""
    parent = os.getppid()
    end = time.monotonic() + seconds
    while (remaining := end - time.monotonic()) > 0 and os.getppid() == parent:
        time.sleep(min(remaining, 0.5))
