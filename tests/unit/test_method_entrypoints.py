"""The two entry points over the same code, and locality by construction.

``swarm_step`` (what the simulator calls, all agents at once) and ``agent_step`` /
``AgentController.step`` (what one drone's controller calls, from its ``LocalView``) must give the
same numbers. The local views here are built by hand from positions, headings and the arena's
geometry, independently of the package's neighbour search and wall contacts.
"""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from cfswarm.arena import Arena
from cfswarm.method import (
    AgentController,
    FieldScale,
    LocalView,
    MethodParams,
    Setpoint,
    StepResult,
    agent_step,
    preset,
    swarm_step,
)

ARENA = Arena(0.0, 6.5, 0.0, 4.0)
SCALE = FieldScale(0.0, 255.0, "low")
TOL = {"rtol": 1e-12, "atol": 1e-12}

# Inward normals of x_min, x_max, y_min, y_max, written out here rather than taken from the arena.
NORMALS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])

# Setpoint field → StepResult field; own_value is checked against the sensed values.
SETPOINT_FROM_RESULT = {
    "velocity_m_s": "velocity_m_s", "heading_rad": "heading_rad", "speed_m_s": "speed_m_s",
    "turn_rate_rad_s": "turn_rate_rad_s", "sigma_m": "sigma_m", "proximal": "proximal",
    "alignment": "alignment", "boundary": "boundary", "total": "total",
}


def random_swarm(n: int, seed: int, arena: Arena = ARENA,
                 min_separation_m: float = 0.35) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (n, 2) with a minimum separation, headings (n,), sensed values (n,)."""
    rng = np.random.default_rng(seed)
    positions: list[np.ndarray] = []
    while len(positions) < n:
        p = rng.uniform([arena.x_min + 0.05, arena.y_min + 0.05],
                        [arena.x_max - 0.05, arena.y_max - 0.05])
        if all(np.hypot(*(p - q)) >= min_separation_m for q in positions):
            positions.append(p)
    pos = np.array(positions)
    headings = rng.uniform(-math.pi, math.pi, n)
    # a linear field 0 → 255 along x with ±0.5 sensing noise (values may leave [0, 255])
    values = 255.0 * (pos[:, 0] - arena.x_min) / arena.width_m + rng.uniform(-0.5, 0.5, n)
    return pos, headings, values


def local_view(i: int, params: MethodParams, arena: Arena, positions: np.ndarray,
               headings: np.ndarray, values: np.ndarray) -> LocalView:
    """Agent i's view: neighbours within the sensing range, walls within D_r (by hand)."""
    offsets = positions - positions[i]
    distance = np.hypot(offsets[:, 0], offsets[:, 1])
    seen = (distance <= params.sensing_range_m) & (np.arange(len(positions)) != i)
    x, y = positions[i]
    walls = np.array([x - arena.x_min, arena.x_max - x, y - arena.y_min, arena.y_max - y])
    near = walls < params.boundary_range_m
    return LocalView(own_value=float(values[i]), heading_rad=float(headings[i]),
                     neighbour_offsets_m=offsets[seen], neighbour_headings_rad=headings[seen],
                     wall_distances_m=walls[near], wall_normals=NORMALS[near])


def assert_setpoint_matches(setpoint: Setpoint, result: StepResult, i: int,
                            sensed: float) -> None:
    """Every field of the setpoint equals row i of the swarm result."""
    names = {f.name for f in dataclasses.fields(Setpoint)}
    assert names == set(SETPOINT_FROM_RESULT) | {"own_value"}
    for name, result_name in SETPOINT_FROM_RESULT.items():
        np.testing.assert_allclose(getattr(setpoint, name), getattr(result, result_name)[i],
                                   err_msg=f"agent {i}: {name}", **TOL)
    assert setpoint.own_value == sensed


PARAM_CASES = [
    pytest.param(preset("real-dm", modulation=m, alignment=a), id=f"{m}-align{int(a)}")
    for m in ("flock", "dm", "sm") for a in (False, True)
] + [
    # D_a > D_p: neighbours in view but outside proximal range; SM on its other targets
    pytest.param(preset("real-dm-alignment", modulation="dm", alignment_range_m=2.5,
                        proximal_range_m=1.2), id="dm-Da>Dp"),
    pytest.param(preset("real-dm-alignment", modulation="sm", sm_target="u_c",
                        sm_strength=0.8, sm_exponent=2.0), id="sm-u_c"),
    pytest.param(preset("real-dm-alignment", modulation="sm", sm_target="u_max"), id="sm-u_max"),
]


@pytest.mark.parametrize("params", PARAM_CASES)
def test_agent_step_equals_swarm_step(params: MethodParams) -> None:
    # Fixture: 30 agents, random headings, noisy linear field, several near walls and corners
    positions, headings, values = random_swarm(30, seed=7)
    # Test
    result = swarm_step(params, SCALE, ARENA, positions, headings, values)
    views = [local_view(i, params, ARENA, positions, headings, values) for i in range(30)]
    # Assert: the scenario exercises neighbours, walls, and neighbours outside D_p
    assert sum(v.neighbour_count for v in views) > 100
    assert sum(len(v.wall_distances_m) for v in views) >= 5
    assert np.any(np.abs(result.boundary) > 0)
    for i, v in enumerate(views):
        assert_setpoint_matches(agent_step(params, SCALE, v), result, i, values[i])


@pytest.mark.parametrize("params", PARAM_CASES[:6])
def test_controllers_follow_the_swarm_over_many_steps(params: MethodParams) -> None:
    # Fixture: one AgentController per agent; each step the swarm is fed the headings the
    # controllers hold (what they share), positions are integrated from the swarm result; 20 steps
    positions, headings, values = random_swarm(30, seed=11)
    start = positions.copy()
    controllers = [AgentController(params, SCALE, h) for h in headings]
    rng = np.random.default_rng(3)
    for _ in range(20):
        values = values + rng.uniform(-0.5, 0.5, len(values))
        shared = np.array([c.heading_rad for c in controllers])
        # Test
        result = swarm_step(params, SCALE, ARENA, positions, shared, values)
        for i, c in enumerate(controllers):
            setpoint = c.step(local_view(i, params, ARENA, positions, shared, values))
            # Assert: same numbers, and the controller keeps the new heading as its own
            assert_setpoint_matches(setpoint, result, i, values[i])
            assert c.heading_rad == setpoint.heading_rad
        positions = positions + result.velocity_m_s * params.dt_s
    assert np.max(np.hypot(*(positions - start).T)) > 0.01  # the swarm did move


def test_a_coincident_neighbour_is_ignored_by_both_entry_points() -> None:
    # Fixture: agents 0 and 1 at the same point (no bearing can be sensed), 2 nearby
    params = preset("real-dm", modulation="dm")
    positions = np.array([[2.0, 2.0], [2.0, 2.0], [2.6, 2.0]])
    headings, values = np.array([0.1, 0.2, 0.3]), np.array([10.0, 20.0, 30.0])
    # Test
    result = swarm_step(params, SCALE, ARENA, positions, headings, values)
    # Assert
    for i in range(3):
        v = local_view(i, params, ARENA, positions, headings, values)
        assert_setpoint_matches(agent_step(params, SCALE, v), result, i, values[i])
        assert np.all(np.isfinite(result.total[i]))


# --------------------------------------------------------------------------------------------
# Locality by construction
# --------------------------------------------------------------------------------------------

def test_local_view_holds_exactly_what_method_md_lists() -> None:
    # Own value, own heading, neighbour offsets and headings, wall distances and normals
    assert {f.name for f in dataclasses.fields(LocalView)} == {
        "own_value", "heading_rad", "neighbour_offsets_m", "neighbour_headings_rad",
        "wall_distances_m", "wall_normals"}


@pytest.mark.parametrize("kwargs", [
    {"neighbour_offsets_m": np.zeros((2, 3)), "neighbour_headings_rad": np.zeros(2)},
    {"neighbour_offsets_m": np.zeros(2), "neighbour_headings_rad": np.zeros(1)},
    {"neighbour_offsets_m": np.zeros((2, 2)), "neighbour_headings_rad": np.zeros(3)},
    {"neighbour_offsets_m": np.zeros((1, 2)), "neighbour_headings_rad": np.zeros((1, 1))},
    {"wall_distances_m": np.zeros(2), "wall_normals": np.zeros((1, 2))},
    {"wall_distances_m": np.zeros((1, 1)), "wall_normals": np.zeros((1, 2))},
    {"wall_distances_m": np.zeros(1), "wall_normals": np.zeros((1, 3))},
])
def test_local_view_rejects_mismatched_shapes(kwargs: dict[str, np.ndarray]) -> None:
    with pytest.raises(ValueError):
        LocalView(own_value=0.0, heading_rad=0.0, **kwargs)


def test_local_view_arrays_are_read_only_copies() -> None:
    # Fixture
    offsets = np.array([[1.0, 0.0]])
    v = LocalView(own_value=1.0, heading_rad=0.0, neighbour_offsets_m=offsets,
                  neighbour_headings_rad=np.array([0.5]), wall_distances_m=np.array([0.3]),
                  wall_normals=np.array([[1.0, 0.0]]))
    # Test / Assert: no writing into the view, no rebinding, no aliasing of the caller's array
    for name in ("neighbour_offsets_m", "neighbour_headings_rad", "wall_distances_m",
                 "wall_normals"):
        arr = getattr(v, name)
        assert arr.dtype == np.float64 and not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 9.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.own_value = 2.0  # type: ignore[misc]
    offsets[0, 0] = 5.0
    assert v.neighbour_offsets_m[0, 0] == 1.0


def test_empty_local_view_has_well_shaped_arrays() -> None:
    v = LocalView(own_value=0.0, heading_rad=0.0)
    assert v.neighbour_offsets_m.shape == (0, 2) and v.neighbour_headings_rad.shape == (0,)
    assert v.wall_distances_m.shape == (0,) and v.wall_normals.shape == (0, 2)
    assert v.neighbour_count == 0


def test_agent_step_sees_only_params_scale_and_view() -> None:
    assert list(inspect.signature(agent_step).parameters) == ["params", "scale", "view"]
    assert list(inspect.signature(AgentController.step).parameters) == ["self", "view"]


def test_same_view_same_setpoint() -> None:
    # Fixture: one agent's view, and the same agent's view in a world shifted by (37.5, −12.25)
    params = preset("real-dm-alignment", modulation="dm")
    positions, headings, values = random_swarm(30, seed=5)
    shift = np.array([37.5, -12.25])
    moved = Arena(ARENA.x_min + shift[0], ARENA.x_max + shift[0],
                  ARENA.y_min + shift[1], ARENA.y_max + shift[1])
    i = int(np.argmin(positions[:, 0]))  # the agent nearest x_min, so walls are in view
    # Test
    a = local_view(i, params, ARENA, positions, headings, values)
    b = local_view(i, params, moved, positions + shift, headings, values)
    first, again = agent_step(params, SCALE, a), agent_step(params, SCALE, a)
    shifted = agent_step(params, SCALE, b)
    # Assert: calling twice changes nothing; the shifted world gives the same view and setpoint
    assert first == again
    assert len(a.wall_distances_m) > 0
    np.testing.assert_allclose(b.neighbour_offsets_m, a.neighbour_offsets_m, atol=1e-12)
    for f in dataclasses.fields(Setpoint):
        np.testing.assert_allclose(getattr(shifted, f.name), getattr(first, f.name),
                                   rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("modulation", ["flock", "dm", "sm"])
def test_swarm_step_is_invariant_to_translating_the_world(modulation: str) -> None:
    # Fixture
    params = preset("real-dm", modulation=modulation, alignment=True)
    positions, headings, values = random_swarm(30, seed=9)
    shift = np.array([-120.25, 44.5])
    moved = Arena(ARENA.x_min + shift[0], ARENA.x_max + shift[0],
                  ARENA.y_min + shift[1], ARENA.y_max + shift[1])
    # Test
    here = swarm_step(params, SCALE, ARENA, positions, headings, values)
    there = swarm_step(params, SCALE, moved, positions + shift, headings, values)
    # Assert: identical up to floating point
    for f in dataclasses.fields(StepResult):
        np.testing.assert_allclose(getattr(there, f.name), getattr(here, f.name),
                                   rtol=1e-9, atol=1e-9, err_msg=f.name)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_setpoint_is_invariant_to_neighbour_and_wall_order(seed: int) -> None:
    # Fixture: a corner agent with many neighbours; shuffle neighbours (offsets with their
    # headings) and walls (distances with their normals)
    params = preset("real-dm-alignment", modulation="dm")
    positions, headings, values = random_swarm(30, seed=4)
    positions[:5] = [[0.3, 0.2], [0.9, 0.3], [0.4, 0.9], [1.2, 1.1], [1.8, 0.4]]
    v = local_view(0, params, ARENA, positions, headings, values)
    rng = np.random.default_rng(seed)
    k, w = rng.permutation(v.neighbour_count), rng.permutation(len(v.wall_distances_m))
    shuffled = LocalView(own_value=v.own_value, heading_rad=v.heading_rad,
                         neighbour_offsets_m=v.neighbour_offsets_m[k],
                         neighbour_headings_rad=v.neighbour_headings_rad[k],
                         wall_distances_m=v.wall_distances_m[w], wall_normals=v.wall_normals[w])
    # Test
    a, b = agent_step(params, SCALE, v), agent_step(params, SCALE, shuffled)
    # Assert
    assert v.neighbour_count >= 3 and len(v.wall_distances_m) == 2
    for f in dataclasses.fields(Setpoint):
        np.testing.assert_allclose(getattr(b, f.name), getattr(a, f.name), **TOL)
