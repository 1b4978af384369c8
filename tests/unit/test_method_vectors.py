"""The method's vectors against hand-computed values (docs/method.md, "The vectors").

Every expected number below is worked out by hand in the comment next to it, from the equations in
method.md, not by calling the implementation's formula again:

    p_i = Σ_m −ε (2σ⁴/d⁵ − σ²/d³) û_im        (d ≤ D_p; negative magnitude = repulsion)
    h_i = unit(Σ_{j ∈ {i} ∪ N_a(i)} (cos θ_j, sin θ_j))      (d ≤ D_a)
    r_i = Σ_b k_rep (1/L_b − 1/L_0) n̂_b / L_b³              (L_b < D_r)
    f_i = α p_i + β h_i + γ r_i
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cfswarm.arena import Arena
from cfswarm.method import (
    FieldScale,
    LocalView,
    MethodParams,
    Setpoint,
    agent_step,
    preset,
    swarm_step,
)

SCALE = FieldScale(0.0, 255.0, "low")
RT = math.sqrt(0.5)  # 1/√2 = 0.7071067811865476


def flock_params(sigma_m: float = 0.5, **changes: float) -> MethodParams:
    """Real-drone constants (ε 12, D_p 2, k_rep 50, L_0 0.5, D_r 0.5), no modulation, σ fixed."""
    return preset("real-dm", modulation="flock", sigma_flock_m=sigma_m, **changes)


def view(own_value: float = 0.0, heading: float = 0.0,
         offsets: list[list[float]] | None = None, headings: list[float] | None = None,
         walls: list[float] | None = None, normals: list[list[float]] | None = None) -> LocalView:
    """A local view from plain lists (empty when not given)."""
    return LocalView(own_value=own_value, heading_rad=heading,
                     neighbour_offsets_m=np.array(offsets or [], dtype=float).reshape(-1, 2),
                     neighbour_headings_rad=np.array(
                         headings if headings is not None else [0.0] * len(offsets or [])),
                     wall_distances_m=np.array(walls or [], dtype=float),
                     wall_normals=np.array(normals or [], dtype=float).reshape(-1, 2))


def proximal(params: MethodParams, v: LocalView) -> tuple[float, float]:
    return agent_step(params, SCALE, v).proximal


# --------------------------------------------------------------------------------------------
# Proximal control p
# --------------------------------------------------------------------------------------------

def test_proximal_single_neighbour_closer_than_equilibrium_repels() -> None:
    # Fixture: σ = 0.5 (equilibrium √2·0.5 ≈ 0.707 m), neighbour 0.5 m straight ahead (+x)
    params = flock_params(sigma_m=0.5)
    # Test
    p = proximal(params, view(offsets=[[0.5, 0.0]]))
    # Assert: σ⁴ = 0.0625, σ² = 0.25, d⁵ = 0.03125, d³ = 0.125
    #   2σ⁴/d⁵ = 4, σ²/d³ = 2  →  magnitude −12·(4 − 2) = −24  →  p = −24·(1, 0), away from m
    assert p == pytest.approx((-24.0, 0.0), abs=1e-12)


def test_proximal_single_neighbour_beyond_equilibrium_attracts() -> None:
    # Fixture: σ = 0.5, neighbour at (0.6, 0.8), d = 1
    params = flock_params(sigma_m=0.5)
    # Test
    p = proximal(params, view(offsets=[[0.6, 0.8]]))
    # Assert: 2σ⁴/d⁵ − σ²/d³ = 0.125 − 0.25 = −0.125 → magnitude +1.5 → p = 1.5·(0.6, 0.8)
    assert p == pytest.approx((0.9, 1.2), abs=1e-12)


def test_proximal_at_exactly_d_p_counts_and_beyond_is_zero() -> None:
    # Fixture: σ = 0.5, D_p = 2
    params = flock_params(sigma_m=0.5)
    # Test
    at_range = proximal(params, view(offsets=[[-2.0, 0.0]]))
    beyond = proximal(params, view(offsets=[[1.5, 2.0]]))  # d = 2.5
    # Assert: d = 2: 2·0.0625/32 = 0.00390625, 0.25/8 = 0.03125, difference −0.02734375,
    #   magnitude −12·(−0.02734375) = +0.328125 (attraction towards −x)
    assert at_range == pytest.approx((-0.328125, 0.0), abs=1e-15)
    assert beyond == (0.0, 0.0)


def test_proximal_sums_over_neighbours() -> None:
    # Fixture: the three neighbours above in one view
    params = flock_params(sigma_m=0.5)
    # Test
    p = proximal(params, view(offsets=[[0.5, 0.0], [0.6, 0.8], [1.5, 2.0]]))
    # Assert: (−24, 0) + (0.9, 1.2) + (0, 0)
    assert p == pytest.approx((-23.1, 1.2), abs=1e-12)


def test_proximal_scales_with_epsilon() -> None:
    # Fixture: ε = 3 instead of 12, neighbour 0.5 m ahead, σ = 0.5
    params = flock_params(sigma_m=0.5, epsilon=3.0)
    # Test
    p = proximal(params, view(offsets=[[0.5, 0.0]]))
    # Assert: −3·(4 − 2) = −6
    assert p == pytest.approx((-6.0, 0.0), abs=1e-12)


@pytest.mark.parametrize(("own_value", "expected_px"), [
    # b = 0 → σ = 0.8: 2·0.4096 − 0.64 = 0.1792 → −12·0.1792 = −2.1504 (repelled: 1 < 1.131)
    (0.0, -2.1504),
    # b = 1 → σ = 0.5: 0.125 − 0.25 = −0.125 → +1.5 (attracted: 1 > 0.707)
    (255.0, 1.5),
])
def test_proximal_uses_dm_sigma_of_own_value(own_value: float, expected_px: float) -> None:
    # Fixture: DM, σ ∈ [0.5, 0.8], neighbour 1 m ahead
    params = preset("real-dm", modulation="dm")
    # Test
    p = proximal(params, view(own_value=own_value, offsets=[[1.0, 0.0]]))
    # Assert
    assert p == pytest.approx((expected_px, 0.0), abs=1e-12)


# --------------------------------------------------------------------------------------------
# Equilibrium and pair symmetry
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sigma_m", [0.4, 0.5, 0.7, 0.8])
def test_proximal_is_zero_at_sqrt2_sigma_and_changes_sign_around_it(sigma_m: float) -> None:
    # Fixture: neighbour straight ahead at d_des = √2σ and 0.1 % either side
    params = flock_params(sigma_m=sigma_m)
    d_des = math.sqrt(2.0) * sigma_m
    # Test
    at = proximal(params, view(offsets=[[d_des, 0.0]]))
    inside = proximal(params, view(offsets=[[d_des * 0.999, 0.0]]))
    outside = proximal(params, view(offsets=[[d_des * 1.001, 0.0]]))
    # Assert: zero magnitude at √2σ; repulsion (−x) just inside, attraction (+x) just outside
    assert math.hypot(*at) < 1e-12
    assert inside[0] < 0.0 and inside[1] == 0.0
    assert outside[0] > 0.0 and outside[1] == 0.0


def test_dm_equilibrium_follows_sigma_of_b() -> None:
    # Fixture: DM at b = 0.5 → σ = 0.8 − 0.3·0.5 = 0.65, d_des = √2·0.65
    params = preset("real-dm", modulation="dm")
    d_des = math.sqrt(2.0) * 0.65
    # Test
    p = proximal(params, view(own_value=127.5, offsets=[[0.0, d_des]]))
    # Assert
    assert math.hypot(*p) < 1e-12


@pytest.mark.parametrize("modulation", ["flock", "dm", "sm"])
def test_equal_sigma_pair_gets_equal_and_opposite_proximal_forces(modulation: str) -> None:
    # Fixture: two agents at an arbitrary offset, both sensing the same value → same σ
    params = preset("real-dm", modulation=modulation)
    arena = Arena(-10.0, 10.0, -10.0, 10.0)
    positions = np.array([[0.3, -0.2], [1.1, 0.45]])
    # Test
    r = swarm_step(params, SCALE, arena, positions, np.array([0.4, 2.0]), np.array([80.0, 80.0]))
    # Assert
    np.testing.assert_allclose(r.proximal[0], -r.proximal[1], rtol=1e-15, atol=0.0)
    assert np.linalg.norm(r.proximal[0]) > 0.1


def test_unequal_sigma_pair_both_move_towards_the_larger_sigma_side() -> None:
    # Fixture: DM; A at x = 0 senses 0 (b 0, σ 0.8), B at x = 1 senses 255 (b 1, σ 0.5)
    params = preset("real-dm", modulation="dm")
    arena = Arena(-10.0, 10.0, -10.0, 10.0)
    positions = np.array([[0.0, 0.0], [1.0, 0.0]])
    # Test
    r = swarm_step(params, SCALE, arena, positions, np.zeros(2), np.array([0.0, 255.0]))
    # Assert: A: −12·(2·0.4096 − 0.64) = −2.1504 along û_AB = +x → (−2.1504, 0), pushed out
    #         B: −12·(0.125 − 0.25) = +1.5 along û_BA = −x → (−1.5, 0), pulled in
    #         both towards −x, i.e. towards A, the member with the larger σ
    np.testing.assert_allclose(r.sigma_m, [0.8, 0.5], rtol=1e-15)
    np.testing.assert_allclose(r.proximal, [[-2.1504, 0.0], [-1.5, 0.0]], atol=1e-12)


# --------------------------------------------------------------------------------------------
# Heading alignment h
# --------------------------------------------------------------------------------------------

ALIGN = preset("real-dm-alignment", modulation="flock")  # β = 2, D_a = 2


@pytest.mark.parametrize(("own", "neighbours", "expected"), [
    # alone: unit((cos π/3, sin π/3)) = (0.5, 0.8660254037844386)
    (math.pi / 3, [], (0.5, 0.8660254037844386)),
    # (1, 0) + (0, 1) = (1, 1) → (1/√2, 1/√2)
    (0.0, [math.pi / 2], (RT, RT)),
    # own heading counts: (−1, 0) + (0, 1) = (−1, 1) → (−1/√2, 1/√2)
    (math.pi, [math.pi / 2], (-RT, RT)),
    # (1, 0) + (0, 1) + (0, −1) = (1, 0): without the own term this would cancel to zero
    (0.0, [math.pi / 2, -math.pi / 2], (1.0, 0.0)),
    # (1, 0) + (−1, 0) = 0 → zero vector, not NaN
    (0.0, [math.pi], (0.0, 0.0)),
    # (1, 0) + (−½, √3/2) + (−½, −√3/2) = 0
    (0.0, [2 * math.pi / 3, -2 * math.pi / 3], (0.0, 0.0)),
])
def test_alignment_values(own: float, neighbours: list[float],
                          expected: tuple[float, float]) -> None:
    # Fixture: neighbours 1 m away on a ring (inside D_a), their headings as given
    offsets = [[math.cos(k), math.sin(k)] for k in range(len(neighbours))]
    # Test
    h = agent_step(ALIGN, SCALE, view(heading=own, offsets=offsets, headings=neighbours)).alignment
    # Assert
    assert h == pytest.approx(expected, abs=1e-12)
    assert all(math.isfinite(c) for c in h)


def test_alignment_ignores_neighbours_beyond_d_a() -> None:
    # Fixture: D_a = 1; one neighbour at 1.5 m heading +y (sensed, but outside D_a)
    params = ALIGN.with_(alignment_range_m=1.0)
    # Test
    h = agent_step(params, SCALE, view(heading=0.0, offsets=[[1.5, 0.0]],
                                       headings=[math.pi / 2])).alignment
    # Assert: only the own heading remains
    assert h == pytest.approx((1.0, 0.0), abs=1e-15)


def test_alignment_is_off_with_beta_zero() -> None:
    # Fixture: β = 0 (real-dm), neighbour with a different heading
    params = preset("real-dm", modulation="flock")
    # Test
    s = agent_step(params, SCALE, view(heading=0.0, offsets=[[1.0, 0.0]], headings=[1.0]))
    # Assert: h does not enter f, and is reported as zero
    assert s.alignment == (0.0, 0.0)
    assert s.total == pytest.approx(s.proximal, abs=1e-15)


# --------------------------------------------------------------------------------------------
# Boundary avoidance r
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("distance", "normal", "expected"), [
    # L 0.25: 1/L − 1/L_0 = 4 − 2 = 2, L³ = 0.015625 → 50·2/0.015625 = 6400 along n̂ = +x
    (0.25, [1.0, 0.0], (6400.0, 0.0)),
    # L 0.4: 2.5 − 2 = 0.5, L³ = 0.064 → 50·0.5/0.064 = 390.625 along n̂ = −y
    (0.4, [0.0, -1.0], (0.0, -390.625)),
    # any inward normal: 390.625·(0.6, 0.8) = (234.375, 312.5)
    (0.4, [0.6, 0.8], (234.375, 312.5)),
    # L = D_r = 0.5 is not inside D_r; beyond it nothing either (the formula would pull outwards)
    (0.5, [1.0, 0.0], (0.0, 0.0)),
    (0.7, [1.0, 0.0], (0.0, 0.0)),
])
def test_boundary_single_wall(distance: float, normal: list[float],
                              expected: tuple[float, float]) -> None:
    # Fixture / Test
    r = agent_step(flock_params(), SCALE, view(walls=[distance], normals=[normal])).boundary
    # Assert
    assert r == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_boundary_corner_sums_both_walls() -> None:
    # Fixture: x_min wall at 0.25 (n̂ +x) and y_min wall at 0.4 (n̂ +y)
    v = view(walls=[0.25, 0.4], normals=[[1.0, 0.0], [0.0, 1.0]])
    # Test
    r = agent_step(flock_params(), SCALE, v).boundary
    # Assert: (6400, 0) + (0, 390.625)
    assert r == pytest.approx((6400.0, 390.625), rel=1e-12)


def test_boundary_through_arena_geometry_in_a_corner() -> None:
    # Fixture: arena [0, 6.5] × [0, 4]; agent at (0.25, 0.4) is 0.25 from x_min, 0.4 from y_min,
    # 6.25 and 3.6 from the others
    arena = Arena(0.0, 6.5, 0.0, 4.0)
    # Test
    r = swarm_step(flock_params(), SCALE, arena, np.array([[0.25, 0.4]]), np.zeros(1),
                   np.zeros(1))
    # Assert
    np.testing.assert_allclose(r.boundary, [[6400.0, 390.625]], rtol=1e-12)


def test_boundary_from_the_far_walls_points_back_in() -> None:
    # Fixture: agent 0.25 from x_max and 0.4 from y_max
    arena = Arena(0.0, 6.5, 0.0, 4.0)
    # Test
    r = swarm_step(flock_params(), SCALE, arena, np.array([[6.25, 3.6]]), np.zeros(1),
                   np.zeros(1))
    # Assert: inward normals −x and −y
    np.testing.assert_allclose(r.boundary, [[-6400.0, -390.625]], rtol=1e-12)


def test_no_boundary_force_in_the_middle_of_the_arena() -> None:
    # Fixture: every wall ≥ D_r = 0.5 away (0.5 exactly from x_min)
    arena = Arena(0.0, 6.5, 0.0, 4.0)
    # Test
    r = swarm_step(flock_params(), SCALE, arena, np.array([[0.5, 2.0], [3.0, 2.0]]),
                   np.zeros(2), np.zeros(2))
    # Assert
    np.testing.assert_array_equal(r.boundary, np.zeros((2, 2)))


# --------------------------------------------------------------------------------------------
# Total f = α p + β h + γ r
# --------------------------------------------------------------------------------------------

def test_total_is_weighted_sum() -> None:
    # Fixture: α 2, β 3, γ 0.5; σ 0.5; neighbour at (0, 1) heading +y; own heading 0;
    # wall at 0.4 with n̂ = −y
    params = flock_params(sigma_m=0.5, alpha=2.0, beta=3.0, gamma=0.5)
    v = view(heading=0.0, offsets=[[0.0, 1.0]], headings=[math.pi / 2],
             walls=[0.4], normals=[[0.0, -1.0]])
    # Test
    s: Setpoint = agent_step(params, SCALE, v)
    # Assert: p = (0, 1.5); h = (1/√2, 1/√2); r = (0, −390.625)
    #   f = 2·(0, 1.5) + 3·(0.70710678, 0.70710678) + 0.5·(0, −390.625)
    #     = (2.1213203435596424, 3 + 2.1213203435596424 − 195.3125) = (2.12132034, −190.19117966)
    assert s.proximal == pytest.approx((0.0, 1.5), abs=1e-12)
    assert s.alignment == pytest.approx((RT, RT), abs=1e-12)
    assert s.boundary == pytest.approx((0.0, -390.625), rel=1e-12)
    assert s.total == pytest.approx((2.1213203435596424, -190.19117965644036), rel=1e-12)
