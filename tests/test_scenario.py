import pytest

from apdt.scenario import PRESETS, Scenario


def test_paper_preset_is_the_paper_table():
    s = Scenario.preset("paper")
    assert (s.horizon, s.slot_s, s.half_width_m, s.altitude_m) == (100, 5.0, 250.0, 60.0)
    assert s.uav_start_m == (100.0, 100.0) and s.d_max_m == 90.0 and s.v_max_mps == 20.0
    assert (s.p_fly_w, s.p_hover_w, s.energy_budget_j) == (110.0, 80.0, 90_000.0)
    assert (s.packet_bits, s.p_user_w, s.bandwidth_hz, s.noise_dbw) == (30e6, 0.5, 1e6, -140.0)
    assert s.channel == "alhourani_urban" and s.mobility == "gauss_markov"
    assert s.density == 20 and s.num_users is None and s.max_users == 40
    assert s.noise_w == pytest.approx(1e-14)


def test_binding_budget_is_half_the_maximum_flight():
    # T [P_h delta + (P_f - P_h) d_max / (2 v_max)] = 100 (400 + 30 * 90 / 40) = 46 750 J
    assert Scenario.preset("binding").energy_budget_j == pytest.approx(46_750.0)
    contested = Scenario.preset("contested")
    assert contested.energy_budget_j == pytest.approx(46_750.0)
    assert contested.packet_bits == 90e6 and contested.channel == "alhourani_urban"


def test_slot_energy_range_of_the_paper():
    low, high = Scenario.preset("paper").slot_energy_range_j
    assert (low, high) == (400.0, pytest.approx(535.0))  # 80*5 and 110*4.5 + 80*0.5


def test_overrides_switch_the_population_kind():
    fixed = Scenario.preset("binding", num_users=13)
    assert fixed.num_users == 13 and fixed.density is None and not fixed.dynamic
    back = fixed.replace(density=17.0)
    assert back.density == 17.0 and back.num_users is None and back.dynamic


@pytest.mark.parametrize(("overrides", "field"), [
    ({"p_fly_w": -1.0}, "p_fly_w"),
    ({"v_max_mps": 18.0}, "d_max_m"),         # 90 / 18 = 5 s, not < delta
    ({"max_users": 0}, "max_users"),
    ({"channel": "rural"}, "channel"),
    ({"num_users": 41}, "num_users"),
    ({"uav_start_m": (300.0, 0.0)}, "uav_start_m"),
    ({"density": -2.0}, "density"),
    ({"horizon": 0}, "horizon"),
])
def test_bad_values_name_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"scenario\.{field}"):
        Scenario.preset("paper", **overrides)


def test_exactly_one_population_kind():
    with pytest.raises(ValueError, match="exactly one of num_users / density"):
        Scenario(num_users=3, density=4.0)
    with pytest.raises(ValueError, match="exactly one of num_users / density"):
        Scenario(num_users=None, density=None)
    with pytest.raises(ValueError, match="exactly one"):
        Scenario.preset("paper", num_users=3, density=4.0)


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="preset='nope'"):
        Scenario.preset("nope")
    with pytest.raises(ValueError, match=r"scenario\.speed: unknown field"):
        Scenario.preset("paper", speed=3)
    assert set(PRESETS) == {"paper", "binding", "contested"}


def test_config_hash_tracks_physics_only():
    a, b = Scenario.preset("paper"), Scenario.preset("paper")
    assert a.config_hash() == b.config_hash()
    assert a.config_hash() != Scenario.preset("binding").config_hash()
