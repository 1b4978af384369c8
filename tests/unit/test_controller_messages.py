"""The controller processes' wire format, and the child loop run in a thread (no spawn).

Locality by construction: a STEP message is exactly the six LocalView fields (its length leaves
no room for anything else), and the child's entry point takes only params, scale, heading and a
connection.
"""

from __future__ import annotations

import inspect
import math
import struct
import threading
from collections.abc import Iterator
from dataclasses import fields
from multiprocessing import Pipe
from multiprocessing.connection import Connection

import numpy as np
import pytest

from cfswarm.method import AgentController, FieldScale, LocalView, MethodParams, preset
from cfswarm.method.localview import Setpoint
from cfswarm.station import controller_worker as wire

SCALE = FieldScale(0.0, 255.0, "low")
PARAMS = preset("real-dm-alignment")
HEADER = struct.calcsize("<BqII")


def random_view(seed: int, k: int = 5, w: int = 2) -> LocalView:
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(w, 2))
    normals /= np.hypot(normals[:, :1], normals[:, 1:])
    return LocalView(own_value=float(rng.uniform(0, 255)), heading_rad=float(rng.uniform(-3, 3)),
                     neighbour_offsets_m=rng.uniform(-1.5, 1.5, (k, 2)),
                     neighbour_headings_rad=rng.uniform(-math.pi, math.pi, k),
                     wall_distances_m=rng.uniform(0.05, 0.5, w), wall_normals=normals)


def assert_views_equal(a: LocalView, b: LocalView) -> None:
    for f in fields(LocalView):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


@pytest.mark.parametrize(("k", "w"), [(0, 0), (1, 0), (7, 2), (30, 4)])
def test_step_message_is_exactly_the_six_view_fields(k: int, w: int) -> None:
    view = random_view(k * 10 + w, k, w)
    data = wire.encode_view(41, view)
    # Header (kind, step, k, w) + 2 scalars + k×3 + w×3 float64: not one byte more.
    assert len(data) == HEADER + 8 * (2 + 3 * k + 3 * w)
    kind, step, kk, ww = struct.unpack_from("<BqII", data)
    assert (kind, step, kk, ww) == (wire.STEP, 41, k, w)
    expected = np.concatenate(([view.own_value, view.heading_rad],
                               view.neighbour_offsets_m.ravel(), view.neighbour_headings_rad,
                               view.wall_distances_m, view.wall_normals.ravel()))
    np.testing.assert_array_equal(np.frombuffer(data, "<f8", offset=HEADER), expected)
    got_step, decoded = wire.decode_view(data)
    assert got_step == 41
    assert_views_equal(decoded, view)


def test_decode_can_substitute_the_controllers_own_heading() -> None:
    view = random_view(3)
    _, decoded = wire.decode_view(wire.encode_view(1, view), heading_rad=0.25)
    assert decoded.heading_rad == 0.25
    assert decoded.own_value == view.own_value


def test_answer_round_trips_every_setpoint_field() -> None:
    sp = AgentController(PARAMS, SCALE, 0.4).step(random_view(5))
    step, back = wire.decode_answer(wire.encode_answer(9, sp))
    assert step == 9
    assert back == sp
    assert len(fields(Setpoint)) == 10  # 15 numbers: 5 pairs + 5 scalars


def test_ready_and_error_round_trip() -> None:
    assert wire.decode_ready(wire.encode_ready(4321)) == 4321
    assert wire.decode_error(wire.encode_error(7, "ValueError: bad")) == (7, "ValueError: bad")
    assert wire.decode_seconds(wire.encode_control(wire.HANG, 0.5)) == 0.5


@pytest.mark.parametrize("data", [b"", b"\x01\x00", wire.encode_view(1, random_view(1))[:-8],
                                  wire.encode_view(1, random_view(1)) + b"\x00" * 8,
                                  wire.encode_control(wire.STOP)])
def test_malformed_step_messages_raise_wire_error(data: bytes) -> None:
    with pytest.raises(wire.WireError):
        wire.decode_view(data)


def test_malformed_replies_raise_wire_error() -> None:
    with pytest.raises(wire.WireError):
        wire.decode_answer(wire.encode_ready(1))
    with pytest.raises(wire.WireError):
        wire.decode_ready(b"\x0b")
    with pytest.raises(ValueError, match="control message"):
        wire.encode_control(wire.STEP)


def test_child_entry_point_takes_only_params_scale_heading_and_a_connection() -> None:
    sig = inspect.signature(wire.run_controller)
    assert list(sig.parameters) == ["params", "scale", "heading_rad", "conn"]
    hints = {name: p.annotation for name, p in sig.parameters.items()}
    assert hints == {"params": "MethodParams", "scale": "FieldScale", "heading_rad": "float",
                     "conn": "Connection"}


@pytest.fixture
def child() -> Iterator[Connection]:
    """``run_controller`` in a thread, heading 0.3; yields the station's end of the pipe."""
    station, worker = Pipe(duplex=True)
    thread = threading.Thread(target=wire.run_controller, args=(PARAMS, SCALE, 0.3, worker))
    thread.start()
    try:
        yield station
    finally:
        station.send_bytes(wire.encode_control(wire.STOP))
        thread.join(5.0)
        station.close()
        assert not thread.is_alive()


def reply(conn: Connection) -> bytes:
    assert conn.poll(5.0), "no reply from the controller within 5 s"
    return conn.recv_bytes()


def test_child_answers_with_its_own_heading_not_the_views(child: Connection) -> None:
    assert wire.reply_kind(reply(child)) == wire.READY
    reference = AgentController(PARAMS, SCALE, 0.3)
    for step in range(1, 5):
        view = random_view(step)  # its heading_rad is random: the child must ignore it
        child.send_bytes(wire.encode_view(step, view))
        got_step, sp = wire.decode_answer(reply(child))
        own = LocalView(view.own_value, reference.heading_rad, view.neighbour_offsets_m,
                        view.neighbour_headings_rad, view.wall_distances_m, view.wall_normals)
        assert got_step == step
        assert sp == reference.step(own)
        assert sp.heading_rad != view.heading_rad


def test_child_reports_a_bad_message_and_lives_on(child: Connection) -> None:
    reply(child)
    child.send_bytes(wire.encode_view(3, random_view(3))[:-8])
    data = reply(child)
    assert wire.reply_kind(data) == wire.ERROR
    step, message = wire.decode_error(data)
    assert step == -1 and "WireError" in message
    child.send_bytes(wire.encode_view(4, random_view(4)))
    assert wire.decode_answer(reply(child))[0] == 4


def test_child_stops_when_the_station_goes_away() -> None:
    station, worker = Pipe(duplex=True)
    thread = threading.Thread(target=wire.run_controller,
                              args=(MethodParams(), SCALE, 0.0, worker))
    thread.start()
    try:
        reply(station)
    finally:
        station.close()
        thread.join(5.0)
    assert not thread.is_alive()
