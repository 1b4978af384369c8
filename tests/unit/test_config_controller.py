"""The controller block: layers merged key by key, resolved via the presets, checked once."""

from __future__ import annotations

import pytest

from cfswarm.config.controller import (
    U_MAX_LIMIT_M_S,
    ControllerLayer,
    method_param_problems,
    resolve_controller,
)
from cfswarm.method.params import PRESETS, MethodParams

DEFAULTS = ("defaults", "controller")
DRONE = ("drones", 3, "controller")


def resolve(*layers: dict[str, object]):
    paths = [DEFAULTS, DRONE]
    return resolve_controller([ControllerLayer(paths[i], values)
                               for i, values in enumerate(layers)])


def test_empty_block_is_the_real_dm_preset() -> None:
    resolved = resolve({})
    assert resolved.params == PRESETS["real-dm"] and resolved.preset_name == "real-dm"
    assert resolved.problems == ()


def test_method_and_overrides_apply_over_the_preset() -> None:
    resolved = resolve({"preset": "real-dm", "method": "sm", "u_max_m_s": 0.1}, {"k1": 0.2})
    assert resolved.params == PRESETS["real-dm"].with_(modulation="sm", u_max_m_s=0.1, k1=0.2)


def test_alignment_swaps_the_real_presets_both_ways() -> None:
    on = resolve({"preset": "real-dm", "alignment": True})
    assert on.params == PRESETS["real-dm-alignment"] and on.preset_name == "real-dm-alignment"
    off = resolve({"preset": "real-dm-alignment", "alignment": False})
    assert off.params == PRESETS["real-dm"] and off.preset_name == "real-dm"
    assert not off.params.alignment


def test_a_drone_layer_overrides_the_defaults_key_by_key() -> None:
    resolved = resolve({"u_max_m_s": 0.12, "sigma_max_m": 0.9}, {"u_max_m_s": 0.1})
    assert resolved.params is not None
    assert (resolved.params.u_max_m_s, resolved.params.sigma_max_m) == (0.1, 0.9)


def test_problems_point_at_the_key_that_set_the_value() -> None:
    # The defaults set sigma_min, the drone a sigma_max below it: the drone's key is at fault.
    resolved = resolve({"sigma_min_m": 0.6}, {"sigma_max_m": 0.55})
    assert [(p.path, p.layer) for p in resolved.problems] == [((*DRONE, "sigma_max_m"), 1)]
    # Only the defaults are wrong: the problem is theirs (the loader then reports it once).
    resolved = resolve({"u_max_m_s": 0.01}, {"k1": 0.2})
    assert [(p.path, p.layer) for p in resolved.problems] == [((*DEFAULTS, "u_max_m_s"), 0)]


def test_a_value_from_the_preset_is_blamed_on_the_preset_key() -> None:
    # u_c = 0.05 comes from the preset; U_max = 0.04 from the drone: the drone's key is at fault.
    resolved = resolve({"preset": "real-dm"}, {"u_max_m_s": 0.04})
    assert [p.path for p in resolved.problems] == [(*DRONE, "u_max_m_s")]


def test_unknown_preset() -> None:
    resolved = resolve({"preset": "nope"})
    assert resolved.params is None
    assert resolved.problems[0].path == (*DEFAULTS, "preset")
    assert "choose one of real-dm, real-dm-alignment" in resolved.problems[0].message


def test_alignment_cannot_be_contradicted_by_beta() -> None:
    resolved = resolve({"alignment": False, "beta": 2.0})
    assert [p.path for p in resolved.problems] == [(*DEFAULTS, "beta")]


@pytest.mark.parametrize(("changes", "names"), [
    ({"epsilon": 0.0}, ("epsilon",)),
    ({"proximal_range_m": -1.0}, ("proximal_range_m",)),
    ({"alpha": -0.1}, ("alpha",)),
    ({"k2": 0.0}, ("k2",)),
    ({"u_max_m_s": U_MAX_LIMIT_M_S + 0.01}, ("u_max_m_s",)),
    ({"u_c_m_s": 0.2}, ("u_c_m_s", "u_max_m_s")),
    ({"sigma_min_m": 0.9}, ("sigma_min_m", "sigma_max_m")),
    ({"sm_strength": 1.01}, ("sm_strength",)),
    ({"sm_strength": -0.01}, ("sm_strength",)),
    ({"sm_exponent": 0.0}, ("sm_exponent",)),
    ({"rate_hz": 101.0}, ("rate_hz",)),
    ({"k_rep": float("nan")}, ("k_rep",)),
])
def test_method_param_ranges(changes: dict[str, float], names: tuple[str, ...]) -> None:
    found = method_param_problems(MethodParams().with_(**changes))
    assert [n for n, _ in found] == [names]


def test_presets_and_the_limit_itself_are_in_range() -> None:
    for params in PRESETS.values():
        assert method_param_problems(params) == []
    assert method_param_problems(MethodParams(u_max_m_s=U_MAX_LIMIT_M_S)) == []
    assert method_param_problems(MethodParams(sm_strength=0.0, u_c_m_s=0.0)) == []
