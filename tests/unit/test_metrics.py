"""The method's metrics against hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cfswarm import metrics


def test_order_parameter_is_one_when_aligned_and_zero_when_opposed() -> None:
    assert metrics.order_parameter(np.full(5, 0.7)) == pytest.approx(1.0)
    assert metrics.order_parameter(np.array([0.0, math.pi])) == pytest.approx(0.0, abs=1e-12)
    # three headings 0, 90°, 180°: the sum is (0, 1), so order = 1/3
    assert metrics.order_parameter(np.array([0.0, math.pi / 2, math.pi])) == pytest.approx(1 / 3)


def test_groups_are_connected_components_within_range() -> None:
    # Fixture: a chain 0–1–2 (1.5 m links), and a lone agent 5 m away
    positions = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 0.0], [8.0, 0.0]])
    # Assert: the chain is one group though its ends are 3 m apart
    assert metrics.group_count(positions, 2.0) == 2
    labels = metrics.group_labels(positions, 2.0)
    assert labels[0] == labels[1] == labels[2] != labels[3]
    assert metrics.group_count(positions, 1.0) == 4
    assert metrics.group_count(np.empty((0, 2)), 2.0) == 0


def test_min_distance_and_collisions() -> None:
    positions = np.array([[0.0, 0.0], [0.3, 0.4], [2.0, 0.0], [2.1, 0.0]])
    assert metrics.min_distance(positions) == pytest.approx(0.1)
    pairs = metrics.colliding_pairs(positions, 0.15)
    assert pairs.tolist() == [[2, 3]]
    assert metrics.min_distance(positions[:1]) == math.inf


def test_centroid_and_mean_local_value() -> None:
    assert metrics.centroid(np.array([[0.0, 0.0], [2.0, 4.0]])) == (1.0, 2.0)
    assert metrics.mean_local_value(np.array([10.0, 20.0, 60.0])) == pytest.approx(30.0)
