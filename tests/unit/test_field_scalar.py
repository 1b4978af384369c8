"""ScalarField: validation, nearest-cell lookup, sensing noise, normalisation."""

from __future__ import annotations

import pickle
import timeit

import numpy as np
import pytest

from cfswarm.arena import Arena
from cfswarm.errors import FieldError
from cfswarm.field import ScalarField

# 4 m × 2 m arena, 4 × 2 cells of 1 m: cell (iy, ix) spans x ∈ [ix, ix+1) − 1, y ∈ [iy, iy+1) − 1.
ARENA = Arena(-1.0, 3.0, -1.0, 1.0)
GRID = np.array([[0.0, 1.0, 2.0, 3.0],       # row 0: y ∈ [−1, 0)
                 [10.0, 11.0, 12.0, 13.0]])  # row 1: y ∈ [0, 1)


def field(**kwargs: object) -> ScalarField:
    return ScalarField.from_array(GRID, ARENA, **kwargs)  # type: ignore[arg-type]


def test_attributes_and_geometry() -> None:
    f = field(prefer="high", noise=0.5)
    assert f.shape == (2, 4)
    assert f.cell_size_m == pytest.approx((1.0, 1.0))
    assert (f.value_min, f.value_max) == (0.0, 13.0)
    assert f.prefer == "high" and f.noise == 0.5 and f.source is None
    assert f.scale.value_min == 0.0 and f.scale.value_max == 13.0 and f.scale.prefer == "high"
    assert f.values.dtype == np.float64


def test_values_are_a_read_only_copy() -> None:
    source = GRID.copy()
    f = ScalarField.from_array(source, ARENA)
    source[0, 0] = 99.0
    assert f.values[0, 0] == 0.0
    with pytest.raises(ValueError):
        f.values[0, 0] = 5.0
    with pytest.raises(AttributeError):
        f.noise = 1.0  # type: ignore[misc]


def test_pickles_for_worker_processes() -> None:
    f = field(prefer="high", noise=0.25, value_range=(-1.0, 20.0))
    g = pickle.loads(pickle.dumps(f))
    np.testing.assert_array_equal(g.values, f.values)
    assert not g.values.flags.writeable
    assert (g.arena, g.value_min, g.value_max, g.prefer, g.noise) == (ARENA, -1.0, 20.0, "high",
                                                                       0.25)
    np.testing.assert_array_equal(g.sample([[2.5, 0.5]]), [13.0])


def test_sample_reads_the_cell_holding_each_point() -> None:
    f = field()
    points = np.array([[-0.5, -0.5], [0.5, -0.5], [2.9, -0.1], [-0.9, 0.1], [2.5, 0.9]])
    np.testing.assert_array_equal(f.sample(points), [0.0, 1.0, 3.0, 10.0, 13.0])


def test_sample_cell_edges_belong_to_the_cell_on_the_plus_side() -> None:
    f = field()
    np.testing.assert_array_equal(f.sample([[0.0, -0.5], [1.0, 0.0], [-1.0, -1.0]]),
                                  [1.0, 12.0, 0.0])


def test_sample_outside_the_arena_uses_the_edge_cell() -> None:
    f = field()
    outside = [[-5.0, -5.0], [10.0, -0.5], [0.5, 7.0], [3.0, 1.0], [-1.0001, 0.5]]
    np.testing.assert_array_equal(f.sample(outside), [0.0, 3.0, 11.0, 13.0, 10.0])


def test_sample_shapes_and_non_finite_positions() -> None:
    f = field()
    assert f.sample(np.zeros((0, 2))).shape == (0,)
    assert f.sample(np.zeros((7, 2))).shape == (7,)
    np.testing.assert_array_equal(f.sample([2.5, 0.5]), [13.0])
    np.testing.assert_array_equal(f.sample([[np.inf, -np.inf]]), [3.0])
    with pytest.raises(ValueError, match="NaN"):
        f.sample([[0.0, 0.0], [np.nan, 0.0]])


def test_sense_adds_bounded_uniform_noise_and_clips_to_the_range() -> None:
    f = ScalarField.from_array(GRID, ARENA, noise=0.5)
    rng = np.random.default_rng(1)
    p = np.tile([[1.5, 0.5]], (20_000, 1))  # value 12, well inside [0, 13]
    sensed = f.sense(p, rng)
    assert np.all(np.abs(sensed - 12.0) <= 0.5)
    assert sensed.min() < 11.6 and sensed.max() > 12.4  # spread over the whole band
    assert abs(sensed.mean() - 12.0) < 0.02
    edge = f.sense(np.tile([[-0.5, -0.5]], (1000, 1)), rng)  # value 0 = value_min
    assert edge.min() == 0.0 and edge.max() <= 0.5


def test_sense_is_deterministic_and_draws_even_without_noise() -> None:
    p = np.array([[0.5, 0.5], [2.5, -0.5]])
    noisy = ScalarField.from_array(GRID, ARENA, noise=0.3)
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    np.testing.assert_array_equal(noisy.sense(p, a), noisy.sense(p, b))
    quiet = ScalarField.from_array(GRID, ARENA, noise=0.0)
    rng = np.random.default_rng(7)
    np.testing.assert_array_equal(quiet.sense(p, rng), quiet.sample(p))
    assert rng.bit_generator.state == a.bit_generator.state  # same draws consumed


def test_value_range_overrides_data_range() -> None:
    f = field(value_range=(0.0, 255.0))
    assert (f.value_min, f.value_max) == (0.0, 255.0)
    b = f.scale.undesirability(f.sample([[2.5, 0.5]]))
    assert b[0] == pytest.approx(13.0 / 255.0)


def test_flat_field_needs_a_value_range() -> None:
    with pytest.raises(FieldError, match="same value 7"):
        ScalarField.from_array(np.full((3, 3), 7.0), ARENA)
    flat = ScalarField.from_array(np.full((3, 3), 7.0), ARENA, value_range=(0, 255))
    assert flat.sample([[0.0, 0.0]])[0] == 7.0


@pytest.mark.parametrize(("values", "kwargs", "message"), [
    (np.zeros((2, 2, 2)), {}, "2-D grid"),
    (np.zeros(5), {}, "2-D grid"),
    (np.zeros((0, 3)), {}, "empty"),
    (np.array([[0.0, np.nan], [1.0, 2.0]]), {}, "NaN or infinite, the first at row 0, column 1"),
    (np.array([[0.0, 1.0], [np.inf, 2.0]]), {}, "row 1, column 0"),
    (np.array([["a", "b"]]), {}, "real numbers"),
    (np.array([[1 + 2j, 0]]), {}, "real numbers"),
    (GRID, {"prefer": "middle"}, "prefer must be 'low' or 'high'"),
    (GRID, {"noise": -1.0}, "noise must be"),
    (GRID, {"noise": float("nan")}, "noise must be"),
    (GRID, {"value_range": (5.0, 5.0)}, "lo < hi"),
    (GRID, {"value_range": (0.0,)}, "two numbers"),
    (GRID, {"value_range": (0.0, 10.0)}, r"values span \[0, 13\], outside"),
])
def test_bad_arrays_are_refused(values: np.ndarray, kwargs: dict[str, object],
                                message: str) -> None:
    with pytest.raises(FieldError, match=message) as info:
        ScalarField.from_array(values, ARENA, **kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith("field array: ")


def test_errors_name_the_source() -> None:
    with pytest.raises(FieldError, match=r"^maps/x\.npy: "):
        ScalarField.from_array(np.zeros(3), ARENA, source="maps/x.npy")


def test_sample_10k_points_is_well_under_a_millisecond() -> None:
    f = ScalarField.from_array(np.random.default_rng(0).uniform(0, 255, (100, 163)), ARENA)
    p = np.random.default_rng(1).uniform(-2.0, 4.0, (10_000, 2))
    best_s = min(timeit.repeat(lambda: f.sample(p), number=20, repeat=5)) / 20
    assert best_s < 1e-3
