"""The method does what the thesis says, in the particle simulator, on generated fields.

From several seeds: DM (without alignment) and SM (with alignment) end with a clearly better
mean local value than plain flocking, the flock ends as one group, and nothing collides.
Ten agents, the 6.5 m × 4 m arena, the real-Crazyflie constants, 270 s as in the thesis.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from cfswarm.arena import Arena
from cfswarm.field import ScalarField
from cfswarm.field.make import make
from cfswarm.method import preset
from cfswarm.sim.simulator import ParticleSim, SimSettings

ARENA = Arena(-3.25, 3.25, -2.0, 2.0)
SEEDS = range(5)
AGENTS = 10
DURATION_S = 270.0

pytestmark = pytest.mark.slow


@cache
def field_of(kind: str) -> ScalarField:
    return ScalarField.from_array(make(kind, ARENA), ARENA, noise=0.5)


@cache
def runs(kind: str, modulation: str, alignment: bool) -> tuple[dict[str, object], ...]:
    params = preset("real-dm", modulation=modulation, alignment=alignment)  # type: ignore[arg-type]
    return tuple(
        ParticleSim(params, field_of(kind), ARENA,
                    SimSettings(agents=AGENTS, duration_s=DURATION_S, seed=seed)).run().summary
        for seed in SEEDS)


def mean_end(kind: str, modulation: str, alignment: bool) -> float:
    return float(np.mean([r["mean_local_value_end"] for r in runs(kind, modulation, alignment)]))


@pytest.mark.parametrize("kind", ["source", "heat"])
@pytest.mark.parametrize(("modulation", "alignment", "baseline_alignment", "max_ratio"), [
    ("dm", False, False, 0.6),
    ("sm", True, True, 0.7),
])
def test_modulation_forages_clearly_better_than_flocking(
        kind: str, modulation: str, alignment: bool, baseline_alignment: bool,
        max_ratio: float) -> None:
    method = mean_end(kind, modulation, alignment)
    flock = mean_end(kind, "flock", baseline_alignment)
    assert method < max_ratio * flock, (kind, modulation, method, flock)
    # and against plain flocking without alignment, too
    assert method < mean_end(kind, "flock", False)


@pytest.mark.parametrize("kind", ["source", "heat"])
@pytest.mark.parametrize(("modulation", "alignment"), [
    ("flock", False), ("flock", True), ("dm", False), ("sm", True)])
def test_flock_stays_one_group_without_collisions(kind: str, modulation: str,
                                                 alignment: bool) -> None:
    for summary in runs(kind, modulation, alignment):
        assert summary["groups_end"] == 1, summary
        assert summary["collisions"] == 0, summary
        assert summary["min_distance"] > 0.3, summary  # the fleet's minimum separation


def test_modulation_follows_prefer() -> None:
    """Flipping prefer sends DM to the other end of the field: the effect is the modulation's."""
    low = field_of("source")
    high = ScalarField.from_array(low.values, ARENA, noise=0.5, prefer="high")
    params = preset("real-dm", modulation="dm")
    ends = []
    for f in (low, high):
        summaries = [ParticleSim(params, f, ARENA, SimSettings(agents=AGENTS, duration_s=150,
                                                               seed=seed)).run().summary
                     for seed in range(3)]
        ends.append(np.mean([s["mean_local_value_end"] for s in summaries]))
    assert ends[0] < 100 < ends[1], ends
