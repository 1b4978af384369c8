"""The field maker: the four kinds, the heat solve, seeds, and the shipped maps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import ndimage

from cfswarm.arena import Arena
from cfswarm.field import ScalarField, load_field
from cfswarm.field import make as maker
from cfswarm.field.grid import cell_centres, cell_index, grid_shape, segment_mask
from cfswarm.field.heat import steady_heat

A = maker.DEFAULT_ARENA
SHAPE = grid_shape(A, maker.DEFAULT_CELL_M)
FIELDS = Path(__file__).resolve().parents[2] / "fields"
SHIPPED = {"linear": "linear.npy", "source": "source.npy", "two-sources": "two_sources.npy",
           "heat": "heat.npy"}


def at(values: np.ndarray, x_m: float, y_m: float) -> float:
    return float(values[cell_index(A, values.shape, x_m, y_m)])


def spread_within(values: np.ndarray, radius_m: float, cell_m: float = 0.04) -> np.ndarray:
    """Per cell: max − min of the values within ``radius_m`` (what a flock ~1 m wide can feel)."""
    r = round(radius_m / cell_m)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = xx**2 + yy**2 <= r * r
    return (ndimage.maximum_filter(values, footprint=disc, mode="nearest")
            - ndimage.minimum_filter(values, footprint=disc, mode="nearest"))


def test_grid_shape_of_the_thesis_arena() -> None:
    assert SHAPE == (100, 163)  # 6.5 m / 0.04 m = 162.5 → 163 columns of 0.0399 m
    assert grid_shape(Arena(0, 1, 0, 1), 0.3) == (4, 4)
    with pytest.raises(ValueError):
        grid_shape(A, 0.0)


@pytest.mark.parametrize("kind", maker.KINDS)
def test_every_kind_spans_0_to_255_with_no_options(kind: str) -> None:
    values = maker.make(kind)
    assert values.shape == SHAPE and values.dtype == np.float64
    assert values.min() == 0.0 and values.max() == 255.0
    iy, ix = np.argwhere(values == 0.0).mean(axis=0)
    centre_iy, centre_ix = (SHAPE[0] - 1) / 2, (SHAPE[1] - 1) / 2
    assert abs(ix - centre_ix) > 20 or abs(iy - centre_iy) > 20  # desired spot off-centre


def test_linear_falls_towards_its_angle() -> None:
    east = maker.make("linear", angle_deg=0.0)
    assert np.all(np.diff(east, axis=1) < 0) and np.all(np.diff(east, axis=0) == 0)
    south = maker.make("linear", angle_deg=-90.0)
    assert np.all(np.diff(south, axis=0) > 0)  # rises with y: desired at y_min
    assert np.all(south[0] == 0.0)


def test_source_is_zero_inside_its_radius_and_rises_outside() -> None:
    values = maker.make("source", centre_m=(-2.0, 1.0), radius_m=0.5)
    assert at(values, -2.0, 1.0) == 0.0 and at(values, -2.3, 0.7) == 0.0
    r = [at(values, -2.0 + d, 1.0) for d in (0.6, 1.0, 2.0, 4.0)]
    assert r[0] > 0.0 and r == sorted(r)
    assert at(values, 3.24, -1.99) == 255.0  # the farthest corner


def test_two_sources_have_a_global_and_a_shallower_local_minimum() -> None:
    values = maker.make("two-sources", global_m=(2.0, -1.0), local_m=(-2.0, 1.0),
                        global_radius_m=0.2, local_radius_m=0.2, local_depth=100.0)
    assert at(values, 2.0, -1.0) == 0.0
    assert at(values, -2.0, 1.0) == pytest.approx(100.0)
    # The local well is a true local minimum: its neighbourhood is higher.
    iy, ix = cell_index(A, SHAPE, -2.0, 1.0)
    patch = values[iy - 10:iy + 11, ix - 10:ix + 11]
    assert patch.min() == pytest.approx(100.0) and patch.max() > 110.0


def test_two_sources_refuse_a_local_well_on_the_global_slope() -> None:
    with pytest.raises(ValueError, match="no local minimum"):
        maker.make("two-sources", global_m=(0.0, 0.0), local_m=(0.3, 0.0), local_depth=200.0)


def test_invert_flips_the_scale() -> None:
    np.testing.assert_array_equal(maker.make("source", invert=True), 255.0 - maker.make("source"))


def test_heat_solve_is_exact_for_one_dimensional_conduction() -> None:
    # A hot column at x_max, the x_min edge cold, the y edges insulated: T is linear in x.
    ny, nx = 5, 20
    fixed = np.zeros((ny, nx), dtype=bool)
    fixed[:, -1] = True
    t = steady_heat(np.zeros((ny, nx), dtype=bool), fixed, np.where(fixed, 1.0, 0.0),
                    dx_m=0.1, dy_m=0.1, cold_edges=["x_min"])
    expected = (np.arange(nx) + 0.5) / (nx - 0.5)  # 0 at the x_min edge face, 1 at the column
    np.testing.assert_allclose(t, np.tile(expected, (ny, 1)), atol=1e-12)


def test_heat_satisfies_laplace_and_the_maximum_principle() -> None:
    walls = segment_mask(A, SHAPE, (0.0, -1.0), (0.0, 1.5), 0.08)
    fixed = np.zeros(SHAPE, dtype=bool)
    fixed[cell_index(A, SHAPE, 1.5, 0.0)] = True
    t = steady_heat(walls, fixed, np.where(fixed, 1.0, 0.0), dx_m=6.5 / 163, dy_m=0.04,
                    cold_edges=["x_min"])
    assert np.isnan(t[walls]).all()
    assert np.nanmin(t) > 0.0 and np.nanmax(t) == 1.0
    inner = ~walls & ~fixed
    inner[[0, -1], :] = inner[:, [0, -1]] = False
    near_wall = ndimage.binary_dilation(walls | fixed)
    check = inner & ~near_wall
    gx, gy = (163 / 6.5) ** 2, 1 / 0.04**2
    lap = (gx * (np.roll(t, 1, 1) + np.roll(t, -1, 1) - 2 * t)
           + gy * (np.roll(t, 1, 0) + np.roll(t, -1, 0) - 2 * t))
    assert np.abs(lap[check]).max() < 1e-8 * (gx + gy)


def test_heat_walls_insulate() -> None:
    # A wall between the source and a point shields it: colder than its mirror without a wall.
    src = [maker.HeatSource(0.0, 0.0, 0.1)]
    wall = [((-1.0, -0.8), (-1.0, 0.8))]
    values = maker.make("heat", sources=src, walls_m=wall, cold_edges=["y_min", "y_max"])
    assert at(values, -1.3, 0.0) > at(values, 1.3, 0.0) + 20.0  # behind the wall: less desired
    assert at(values, -1.3, 0.0) - at(values, -0.7, 0.0) > 20.0  # a jump across the wall


def test_heat_hottest_source_is_most_desired() -> None:
    values = maker.make("heat", sources=[maker.HeatSource(-2.0, 0.0, 0.1, 1.0),
                                         maker.HeatSource(2.0, 0.0, 0.1, 3.0)],
                        walls_m=[], cold_edges=["y_min"])
    assert at(values, 2.0, 0.0) == 0.0 and at(values, -2.0, 0.0) > 0.0


@pytest.mark.parametrize(("options", "message"), [
    ({"wall_rects_m": [((-4.0, -0.1), (4.0, 0.1))], "walls_m": [],
      "sources": [maker.HeatSource(0.0, 1.0)]}, "cut off a region"),
    ({"walls_m": [((1.0, -2.0), (1.0, 2.0))], "sources": [maker.HeatSource(1.0, 0.0)]},
     "touches a wall"),
    ({"sources": [maker.HeatSource(9.0, 0.0)]}, "outside the arena"),
    ({"sources": []}, "at least one source"),
    ({"cold_edges": [], "walls_m": []}, "would be flat"),
    ({"cold_edges": ["top"]}, "unknown edge"),
])
def test_heat_refuses_impossible_geometry(options: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        maker.make("heat", **options)


def test_unknown_kind_and_option_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown field kind"):
        maker.make("spiral")
    with pytest.raises(ValueError, match="no option"):
        maker.make("linear", radius_m=1.0)
    with pytest.raises(ValueError, match="more than"):
        maker.make("linear", cell_m=0.001)


@pytest.mark.parametrize("kind", maker.KINDS)
def test_seed_draws_geometry_deterministically(kind: str) -> None:
    a, b, c = (maker.make(kind, seed=s) for s in (3, 3, 4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_explicit_options_beat_the_seed() -> None:
    opts = maker.resolve_options("source", seed=5, centre_m=(0.5, 0.5))
    assert opts["centre_m"] == (0.5, 0.5)
    heat = maker.resolve_options("heat", sources=[maker.HeatSource(-2.0, -1.0)])
    (x0, _), _ = heat["walls_m"][0]
    assert x0 == pytest.approx(-0.9)  # the default walls follow the given source


def test_cell_centres_follow_the_orientation() -> None:
    xx, yy = cell_centres(A, SHAPE)
    assert xx[0, 0] < xx[0, -1] and yy[0, 0] < yy[-1, 0]
    assert yy[0, 0] == pytest.approx(A.y_min + 0.02)


# --- the shipped maps ---------------------------------------------------------------------------

@pytest.mark.parametrize("kind", maker.KINDS)
def test_shipped_map_is_the_makers_default(kind: str) -> None:
    path = FIELDS / SHIPPED[kind]
    assert path.stat().st_size < 300_000
    assert path.with_suffix(".png").stat().st_size < 300_000
    shipped = load_field(path, A)
    np.testing.assert_allclose(shipped.values, maker.make(kind), rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", maker.KINDS)
def test_shipped_maps_can_be_felt_over_a_metre_almost_everywhere(kind: str) -> None:
    values = np.load(FIELDS / SHIPPED[kind])
    spread = spread_within(values, 0.5)  # a 1 m wide patch around each cell
    assert (spread >= 5.0).mean() > 0.95  # ≥ 10 × the ±0.5 sensing noise amplitude
    assert (spread >= 1.0).mean() > 0.995


def test_shipped_heat_map_is_a_heat_field_around_an_off_centre_source() -> None:
    f = ScalarField.from_array(np.load(FIELDS / "heat.npy"), A)
    x_m, y_m = maker.resolve_options("heat")["sources"][0].x_m, 0.6
    assert f.sample([[x_m, y_m]])[0] == 0.0
    assert abs(x_m - A.centre[0]) > 1.0
