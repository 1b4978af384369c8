"""Motion control, modulation and the behaviour they produce (docs/method.md).

    f_x = |f| cos(∠f − θ)   f_y = |f| sin(∠f − θ)
    u = clamp(K1 f_x + u_c, 0, U_max)   ω = clamp(K2 f_y, −ω_max, ω_max)
    θ' = wrap(θ + ω dt)   v = u (cos θ', sin θ')

To put a known force f on a lone agent, the tests use one wall contact with k_rep = 1/128 at
L = 0.25: k_rep (1/L − 1/L_0)/L³ = (1/128)·(4 − 2)/0.015625 = 1 exactly, so r = n̂ (any unit
vector the view hands in) and f = γ n̂.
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
    agent_step,
    desired_sigma,
    preset,
    speed_factor,
    swarm_step,
    wrap_angle,
)

SCALE = FieldScale(0.0, 255.0, "low")


def force_params(gamma: float, modulation: str = "flock", **changes: object) -> MethodParams:
    """Real-dm constants (β 0); with the unit-wall trick below, |f| = γ."""
    return preset("real-dm", modulation=modulation, k_rep=1.0 / 128.0, gamma=gamma, **changes)


def force_view(heading: float, force_angle: float, own_value: float = 0.0) -> LocalView:
    """A lone agent with heading θ and one wall contact whose push points along ``force_angle``."""
    return LocalView(own_value=own_value, heading_rad=heading,
                     wall_distances_m=np.array([0.25]),
                     wall_normals=np.array([[math.cos(force_angle), math.sin(force_angle)]]))


def test_unit_wall_trick_gives_unit_force() -> None:
    # Fixture / Test
    s = agent_step(force_params(gamma=1.0), SCALE, force_view(0.0, 0.3))
    # Assert
    assert s.total == pytest.approx((math.cos(0.3), math.sin(0.3)), abs=1e-15)


# --------------------------------------------------------------------------------------------
# Decomposition and clamps
# --------------------------------------------------------------------------------------------

UNCLAMPED = {"k1": 1.0, "u_c_m_s": 0.0, "u_max_m_s": 100.0, "k2": 1.0, "omega_max_rad_s": 100.0}


@pytest.mark.parametrize(("heading", "force_angle", "gamma", "f_x", "f_y"), [
    # θ = π/6, f = 2·(0, 1): ∠f − θ = π/3 → f_x = 2·cos(π/3) = 1, f_y = 2·sin(π/3) = √3
    (math.pi / 6, math.pi / 2, 2.0, 1.0, 1.7320508075688772),
    # θ = π/4, f = (1, 0): ∠f − θ = −π/4 → f_x = 1/√2, f_y = −1/√2 (force to the right)
    (math.pi / 4, 0.0, 1.0, 0.7071067811865476, -0.7071067811865476),
    # θ = −π/2 (facing −y), f = 3·(−1, 0): ∠f − θ = π − (−π/2) ≡ −π/2 → f_x = 0, f_y = −3
    (-math.pi / 2, math.pi, 3.0, 0.0, -3.0),
])
def test_force_in_heading_frame(heading: float, force_angle: float, gamma: float,
                                f_x: float, f_y: float) -> None:
    # Fixture: K1 = K2 = 1, u_c = 0, no effective clamps → u = f_x, ω = f_y
    params = force_params(gamma, **UNCLAMPED)
    # Test
    s = agent_step(params, SCALE, force_view(heading, force_angle))
    # Assert
    assert s.speed_m_s == pytest.approx(f_x, abs=1e-12)
    assert s.turn_rate_rad_s == pytest.approx(f_y, abs=1e-12)


@pytest.mark.parametrize(("gamma", "force_angle", "expected_u"), [
    (0.2, 0.0, 0.11),           # 0.3·0.2 + 0.05 = 0.11 (inside the clamp)
    (1.0, 0.0, 0.15),           # 0.3·1 + 0.05 = 0.35 → U_max 0.15
    (0.1, math.pi, 0.02),       # 0.3·(−0.1) + 0.05 = 0.02
    (1.0, math.pi, 0.0),        # 0.3·(−1) + 0.05 = −0.25 → 0 (no reversing)
])
def test_speed_clamps(gamma: float, force_angle: float, expected_u: float) -> None:
    # Fixture: real-dm K1 0.3, u_c 0.05, U_max 0.15, heading 0
    params = force_params(gamma)
    # Test
    s = agent_step(params, SCALE, force_view(0.0, force_angle))
    # Assert
    assert s.speed_m_s == pytest.approx(expected_u, abs=1e-15)
    assert math.hypot(*s.velocity_m_s) == pytest.approx(expected_u, abs=1e-15)


@pytest.mark.parametrize(("gamma", "force_angle", "expected_omega"), [
    (2.0, math.pi / 2, 0.2),                      # 0.1·2 = 0.2 (inside)
    (10.0, math.pi / 2, 0.7853981633974483),      # 0.1·10 = 1 → ω_max = π/4
    (10.0, -math.pi / 2, -0.7853981633974483),    # −1 → −π/4
])
def test_turn_rate_clamps(gamma: float, force_angle: float, expected_omega: float) -> None:
    # Fixture: real-dm K2 0.1, ω_max π/4, heading 0, force perpendicular
    params = force_params(gamma)
    # Test
    s = agent_step(params, SCALE, force_view(0.0, force_angle))
    # Assert: heading moves by ω dt with dt = 1/20
    assert s.turn_rate_rad_s == pytest.approx(expected_omega, abs=1e-15)
    assert s.heading_rad == pytest.approx(expected_omega * 0.05, abs=1e-15)


@pytest.mark.parametrize(("heading", "force_angle", "expected_heading"), [
    # π − 0.01 + (π/4)·0.05 = 3.1708625617597 > π → −2π → −3.1123227454199203
    (math.pi - 0.01, math.pi - 0.01 + math.pi / 2, -3.1123227454199203),
    # −π + 0.01 − (π/4)·0.05 = −3.1708625617597 < −π → +2π → 3.1123227454199203
    (-math.pi + 0.01, -math.pi + 0.01 - math.pi / 2, 3.1123227454199203),
])
def test_heading_wraps_across_pi(heading: float, force_angle: float,
                                 expected_heading: float) -> None:
    # Fixture: a large force straight to the left/right → ω = ±ω_max
    params = force_params(100.0)
    # Test
    s = agent_step(params, SCALE, force_view(heading, force_angle))
    # Assert
    assert s.heading_rad == pytest.approx(expected_heading, abs=1e-12)
    assert -math.pi <= s.heading_rad < math.pi


def test_wrap_angle_range() -> None:
    # Fixture
    angles = np.array([math.pi, -math.pi, 1.5 * math.pi, -1.5 * math.pi, 7.0, 0.25])
    # Test
    wrapped = wrap_angle(angles)
    # Assert: [−π, π); π maps to −π; 7 − 2π = 0.7168146928204138
    np.testing.assert_allclose(
        wrapped, [-math.pi, -math.pi, -0.5 * math.pi, 0.5 * math.pi, 0.7168146928204138, 0.25],
        atol=1e-12)
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))


def test_velocity_uses_the_updated_heading() -> None:
    # Fixture: heading 0, force 2 to the left and none forward → u = u_c = 0.05, ω = 0.1·2 = 0.2
    params = force_params(2.0)
    # Test
    s = agent_step(params, SCALE, force_view(0.0, math.pi / 2))
    # Assert: θ' = 0 + 0.2·0.05 = 0.01; v = 0.05·(cos 0.01, sin 0.01)
    assert s.speed_m_s == pytest.approx(0.05, abs=1e-15)
    assert s.heading_rad == pytest.approx(0.01, abs=1e-15)
    assert s.velocity_m_s == pytest.approx((0.049997500020833266, 0.0004999916667083333),
                                           abs=1e-15)
    assert s.velocity_m_s[1] > 0.0  # with the old heading it would be exactly 0


def test_dt_follows_rate() -> None:
    # Fixture: 10 Hz → dt 0.1; ω = 0.2 as above
    params = force_params(2.0, rate_hz=10.0)
    # Test
    s = agent_step(params, SCALE, force_view(0.0, math.pi / 2))
    # Assert: θ' = 0.2·0.1
    assert params.dt_s == pytest.approx(0.1)
    assert s.heading_rad == pytest.approx(0.02, abs=1e-15)


# --------------------------------------------------------------------------------------------
# Modulation: b, σ (DM), speed factor (SM)
# --------------------------------------------------------------------------------------------

def test_undesirability_low_high_and_clipping() -> None:
    # Fixture
    values = np.array([0.0, 63.75, 127.5, 255.0, -10.0, 300.0])
    # Test
    low = FieldScale(0.0, 255.0, "low").undesirability(values)
    high = FieldScale(0.0, 255.0, "high").undesirability(values)
    shifted = FieldScale(100.0, 200.0).undesirability(np.array([100.0, 150.0, 175.0]))
    # Assert: (v − 0)/255, clipped; "high" flips: 1 − b
    np.testing.assert_allclose(low, [0.0, 0.25, 0.5, 1.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(high, [1.0, 0.75, 0.5, 0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(shifted, [0.0, 0.5, 0.75], atol=1e-15)


@pytest.mark.parametrize(("lo", "hi"), [(1.0, 1.0), (2.0, 1.0)])
def test_field_scale_rejects_empty_range(lo: float, hi: float) -> None:
    with pytest.raises(ValueError):
        FieldScale(lo, hi)


def test_dm_sigma_from_b() -> None:
    # Fixture: σ_max 0.8, σ_min 0.5
    b = np.array([0.0, 0.5, 1.0])
    # Test / Assert: 0.8 − 0.3·b
    np.testing.assert_allclose(desired_sigma(preset("real-dm", modulation="dm"), b),
                               [0.8, 0.65, 0.5], atol=1e-15)
    for other in ("flock", "sm"):
        np.testing.assert_array_equal(desired_sigma(preset("real-dm", modulation=other), b),
                                      [0.4, 0.4, 0.4])


@pytest.mark.parametrize(("prefer", "own_value", "sigma"), [
    ("low", 0.0, 0.8), ("low", 127.5, 0.65), ("low", 255.0, 0.5),
    ("high", 0.0, 0.5), ("high", 255.0, 0.8),
])
def test_dm_sigma_reaches_the_setpoint(prefer: str, own_value: float, sigma: float) -> None:
    # Fixture / Test
    s = agent_step(preset("real-dm", modulation="dm"), FieldScale(0.0, 255.0, prefer),
                   LocalView(own_value=own_value, heading_rad=0.0))
    # Assert
    assert s.sigma_m == pytest.approx(sigma, abs=1e-15)


def test_sm_factor() -> None:
    # Fixture
    b = np.array([0.0, 0.5, 1.0])
    sm = preset("real-dm", modulation="sm", sm_strength=0.5, sm_exponent=1.0)
    sm2 = sm.with_(sm_strength=0.8, sm_exponent=2.0)
    # Test / Assert: 1 − 0.5·(1 − b) = [0.5, 0.75, 1]; 1 − 0.8·(1 − b)² = [0.2, 0.8, 1]
    np.testing.assert_allclose(speed_factor(sm, b), [0.5, 0.75, 1.0], atol=1e-15)
    np.testing.assert_allclose(speed_factor(sm2, b), [0.2, 0.8, 1.0], atol=1e-15)
    for other in ("flock", "dm"):
        np.testing.assert_array_equal(speed_factor(sm.with_(modulation=other), b), [1, 1, 1])
    # the defaults (docs/sm-study.md): 1 − 0.95·(1 − b)² = [0.05, 0.7625, 1]
    default = preset("real-dm", modulation="sm")
    assert (default.sm_target, default.sm_strength, default.sm_exponent) == ("u_max", 0.95, 2.0)
    np.testing.assert_allclose(speed_factor(default, b), [0.05, 0.7625, 1.0], atol=1e-15)


@pytest.mark.parametrize(("target", "gamma", "expected_u"), [
    # f_x = 0.2: raw K1 f_x + u_c = 0.06 + 0.05 = 0.11; factor at b = 0 is 0.5
    ("u", 0.2, 0.055),        # 0.11·0.5
    ("u_c", 0.2, 0.085),      # 0.06 + 0.05·0.5
    ("u_max", 0.2, 0.075),    # min(0.11, 0.15·0.5)
    # f_x = 1: raw 0.35
    ("u", 1.0, 0.075),        # clamp 0.15, ·0.5
    ("u_c", 1.0, 0.15),       # 0.3 + 0.025 → clamp 0.15: u_c no longer matters
    ("u_max", 1.0, 0.075),    # clamp 0.075
])
def test_sm_targets(target: str, gamma: float, expected_u: float) -> None:
    # Fixture: SM at the most desired spot (own value 0 → b 0), force along the heading
    params = force_params(gamma, modulation="sm", sm_target=target, sm_strength=0.5,
                          sm_exponent=1.0)
    # Test
    desired = agent_step(params, SCALE, force_view(0.0, 0.0, own_value=0.0))
    worst = agent_step(params, SCALE, force_view(0.0, 0.0, own_value=255.0))
    # Assert: slowed where desired; unmodulated (factor 1) at b = 1; σ stays σ_flock; ω untouched
    assert desired.speed_m_s == pytest.approx(expected_u, abs=1e-15)
    assert worst.speed_m_s == pytest.approx(min(0.3 * gamma + 0.05, 0.15), abs=1e-15)
    assert desired.sigma_m == 0.4
    assert desired.turn_rate_rad_s == worst.turn_rate_rad_s == 0.0


@pytest.mark.parametrize("own_value", [0.0, 100.0, 255.0])
def test_flock_is_unmodulated(own_value: float) -> None:
    # Fixture: the same force as in test_sm_targets, modulation "flock"
    params = force_params(0.2)
    # Test
    s = agent_step(params, SCALE, force_view(0.0, 0.0, own_value=own_value))
    # Assert: σ = σ_flock and u = 0.11 whatever the value
    assert s.sigma_m == 0.4
    assert s.speed_m_s == pytest.approx(0.11, abs=1e-15)
    assert s.own_value == own_value


# --------------------------------------------------------------------------------------------
# Behaviour over many steps (point agents, x += v dt, linear field, no walls in reach)
# --------------------------------------------------------------------------------------------

def linear_field(positions_m: np.ndarray, half_width_m: float) -> np.ndarray:
    """0 at x = −half_width, 255 at x = +half_width, linear in x, clipped outside."""
    return 255.0 * np.clip((positions_m[:, 0] + half_width_m) / (2.0 * half_width_m), 0.0, 1.0)


def fly(params: MethodParams, scale: FieldScale, positions_m: np.ndarray,
        heading_rad: np.ndarray, steps: int, half_width_m: float) -> np.ndarray:
    """Positions after ``steps`` control steps of ``swarm_step`` in a huge arena."""
    arena = Arena(-1000.0, 1000.0, -1000.0, 2000.0)
    pos, head = positions_m.astype(float).copy(), heading_rad.astype(float).copy()
    for _ in range(steps):
        r = swarm_step(params, scale, arena, pos, head, linear_field(pos, half_width_m))
        head = r.heading_rad
        pos = pos + r.velocity_m_s * params.dt_s
    return pos


def group_drift_x(start: np.ndarray, end: np.ndarray, groups: int) -> np.ndarray:
    """(groups,) x displacement of each group's centroid (agents stored group after group)."""
    return (end.reshape(groups, -1, 2).mean(axis=1) - start.reshape(groups, -1, 2).mean(axis=1))[
        :, 0]


# Independent groups flown side by side in one swarm_step: 60 m apart in y, and no agent can
# move more than U_max·t = 0.15·120 = 18 m, so groups never come within D_p of each other.
GROUP_SPACING_M = 60.0


@pytest.mark.parametrize("heading", [math.pi / 2, -math.pi / 2])
def test_dm_pair_across_the_gradient_drifts_to_the_desired_side(heading: float) -> None:
    # Fixture: pair on the x axis (0.6 m apart, along the gradient), both heading along ±y;
    # field 0 → 255 over x ∈ [−5, 5]; 60 s. The setup is mirror symmetric in x, so plain
    # flocking cannot drift in x at all.
    positions = np.array([[-0.3, 0.0], [0.3, 0.0]])
    headings = np.full(2, heading)
    dm = preset("real-dm", modulation="dm")
    # Test
    drift = {name: group_drift_x(positions, fly(p, FieldScale(0, 255, prefer), positions,
                                                 headings, 1200, 5.0), 1)[0]
             for name, p, prefer in (("flock", dm.with_(modulation="flock"), "low"),
                                     ("low", dm, "low"), ("high", dm, "high"))}
    # Assert: measured −2.36 m with prefer low, +2.36 m with prefer high, 0 for flocking
    assert abs(drift["flock"]) < 1e-9
    assert drift["low"] < -1.5
    assert drift["high"] > 1.5


def pair_ensemble(n_pairs: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n_pairs`` pairs 0.8 m apart in random orientations, each with a random common heading."""
    rng = np.random.default_rng(seed)
    positions, headings = [], []
    for k in range(n_pairs):
        a = rng.uniform(-math.pi, math.pi)
        half = 0.4 * np.array([math.cos(a), math.sin(a)])
        centre = np.array([0.0, k * GROUP_SPACING_M])
        positions += [centre + half, centre - half]
        h = rng.uniform(-math.pi, math.pi)
        headings += [h + rng.uniform(-0.3, 0.3), h + rng.uniform(-0.3, 0.3)]
    return np.array(positions), np.array(headings)


def test_dm_pairs_in_random_orientations_drift_to_the_desired_side() -> None:
    # Fixture: 16 pairs, random orientations and headings; field over x ∈ [−5, 5]; 120 s
    positions, headings = pair_ensemble(16, seed=0)
    dm = preset("real-dm", modulation="dm")
    # Test
    drift = {name: group_drift_x(positions, fly(p, FieldScale(0, 255, prefer), positions,
                                                 headings, 2400, 5.0), 16)
             for name, p, prefer in (("flock", dm.with_(modulation="flock"), "low"),
                                     ("low", dm, "low"), ("high", dm, "high"))}
    # Assert: measured means about −1.4 (flock, random headings), −5.6 (low), +3.7 (high)
    assert drift["low"].mean() < drift["flock"].mean() - 2.5
    assert drift["high"].mean() > drift["flock"].mean() + 2.5
    assert (drift["low"] < drift["high"]).sum() >= 14


def hex_flocks(n_flocks: int, seed: int, heading_noise_rad: float) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """``n_flocks`` hexagonal 7-agent clusters (0.6 m), alternately heading +y and −y."""
    rng = np.random.default_rng(seed)
    ring = np.arange(6) * math.pi / 3
    hexagon = np.vstack([[0.0, 0.0], 0.6 * np.column_stack((np.cos(ring), np.sin(ring)))])
    positions, headings = [], []
    for k in range(n_flocks):
        positions.append(hexagon + rng.normal(0.0, 0.03, (7, 2)) + [0.0, k * GROUP_SPACING_M])
        base = math.pi / 2 if k % 2 == 0 else -math.pi / 2
        headings.append(base + rng.uniform(-heading_noise_rad, heading_noise_rad, 7))
    return np.vstack(positions), np.concatenate(headings)


def sm_drifts(sm: MethodParams) -> dict[str, np.ndarray]:
    """x drift of 16 aligned flocks crossing the gradient (x ∈ [−3, 3]) in 120 s."""
    positions, headings = hex_flocks(16, seed=0, heading_noise_rad=0.1)
    return {name: group_drift_x(positions, fly(p, FieldScale(0, 255, prefer), positions,
                                               headings, 2400, 3.0), 16)
            for name, p, prefer in (("flock", sm.with_(modulation="flock"), "low"),
                                    ("low", sm, "low"), ("high", sm, "high"))}


def test_sm_with_alignment_steers_flocks_to_the_desired_side() -> None:
    # Fixture: alignment on; SM applied to the speed clamp (sm_target u_max) with P_u 0.8 — the
    # variant that does steer (see test_sm_default_form_steers_flocks_to_the_desired_side)
    sm = preset("real-dm-alignment", modulation="sm", sm_target="u_max", sm_strength=0.8,
                sm_exponent=1.0)
    # Test
    drift = sm_drifts(sm)
    # Assert: flocking has no preferred side (measured: 8 of 16 flocks to −x, spread ±2 m);
    # SM moves (nearly) every flock to the desired side (measured 16/16 with mean −0.30 m for
    # "low", 15/16 with mean +0.25 m for "high")
    assert 4 <= (drift["flock"] < 0).sum() <= 12
    assert (drift["low"] < 0).sum() >= 14 and drift["low"].mean() < -0.15
    assert (drift["high"] > 0).sum() >= 14 and drift["high"].mean() > 0.15


def test_sm_default_form_steers_flocks_to_the_desired_side() -> None:
    # Fixture: the default SM (clamp U_max, P_u 0.95, E_u 2; docs/sm-study.md) with alignment.
    # The form first tried (u ← u·(1 − 0.5(1 − b))) did not steer: 9/16 flocks, as flocking.
    sm = preset("real-dm-alignment", modulation="sm")
    # Test
    positions, headings = hex_flocks(16, seed=0, heading_noise_rad=0.1)
    drift = group_drift_x(positions, fly(sm, SCALE, positions, headings, 2400, 3.0), 16)
    # Assert
    assert (drift < 0).sum() >= 14 and drift.mean() < -0.15

