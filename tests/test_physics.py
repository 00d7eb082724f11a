import math

import numpy as np
import pytest

from apdt.env.actions import decode_action, encode_action, row_centre, snap_user_component, user_row
from apdt.env.physics import achievable_rate, channel_gain, physics_vector, serves, slot_energy
from apdt.scenario import Scenario

PAPER = physics_vector(Scenario.preset("paper"))
LOS = physics_vector(Scenario.preset("paper", channel="los"))


def test_free_space_gain_and_rate_by_hand():
    # r = 80 m at H = 60 m: d = 100 m, h = 1e-5 / 100^2 = 1e-9, SNR = 1e-9 * 0.5 / 1e-14 = 5e4
    assert channel_gain(80.0, LOS) == pytest.approx(1e-9)
    assert achievable_rate(80.0, LOS) == pytest.approx(1e6 * math.log2(1 + 5e4))


def test_alhourani_urban_gain_straight_below():
    # elevation 90 deg: P_LoS = 1 / (1 + 9.61 exp(-0.16 (90 - 9.61))) = 0.999976...
    p_los = 1 / (1 + 9.61 * math.exp(-0.16 * 80.39))
    # free-space loss at 60 m, 2 GHz: 20 log10(4 pi 2e9 60 / c) = 74.0314 dB
    loss_db = 74.0314 + p_los * 1.0 + (1 - p_los) * 20.0
    assert channel_gain(0.0, PAPER) == pytest.approx(10 ** (-loss_db / 10), rel=1e-4)


def test_alhourani_urban_serves_to_about_1_1_km_when_hovering():
    # docs/protocol.md §3.5: hovering all slot serves a user ~1.1 km away, farther than the area's diagonal
    assert serves(1000.0, 0.0, PAPER) and not serves(1300.0, 0.0, PAPER)
    assert serves(math.hypot(500, 500), 0.0, PAPER)


def test_service_threshold_is_the_rate_inequality():
    # LoS: N/dh <= B log2(1 + beta0 P / (sigma^2 d^2))  <=>  d^2 <= beta0 P / (sigma^2 (2^(N/(B dh)) - 1))
    for distance in (0.0, 20.0, 40.0):
        hover = 5.0 - distance / 20.0
        d2_max = 1e-5 * 0.5 / (1e-14 * (2 ** (30e6 / (1e6 * hover)) - 1))
        radius = math.sqrt(d2_max - 60.0**2)
        assert serves(radius * 0.999, distance, LOS)
        assert not serves(radius * 1.001, distance, LOS)


def test_slot_energy():
    assert slot_energy(0.0, PAPER) == pytest.approx(400.0)   # 80 W * 5 s
    assert slot_energy(90.0, PAPER) == pytest.approx(535.0)  # 110 * 4.5 + 80 * 0.5
    assert slot_energy(40.0, PAPER) == pytest.approx(110 * 2 + 80 * 3)


def test_action_mapping_ends_and_bin_centres():
    assert decode_action(np.array([-1.0, -1.0, -1.0]), 5, PAPER) == (0.0, 0.0, 0)
    d, phi, row = decode_action(np.array([1.0, 0.0, 1.0]), 5, PAPER)
    assert (d, phi, row) == (90.0, math.pi, 4)                 # a3 = 1 is clamped to K - 1
    assert decode_action(np.array([0.0, 0.5, 0.0]), 0, PAPER)[2] == -1  # nobody present
    assert decode_action(np.array([3.0, -7.0, 0.0]), 4, PAPER)[:2] == (90.0, 0.0)  # clipped
    for k in range(1, 41):
        rows = np.arange(k)
        a = encode_action(np.zeros(k), np.zeros(k), rows, np.full(k, k), 90.0)
        np.testing.assert_allclose(a[:, 2], 2 * (rows + 0.5) / k - 1)
        assert [decode_action(x, k, PAPER)[2] for x in a] == list(rows)


def test_user_row_and_snapping_by_hand():
    """K = 4 bins of width 1/2 over [-1, 1]: a3 = -0.6 is in row 0, 0.0 starts row 2, 0.99 is row 3; the
    centres are -0.75, -0.25, 0.25, 0.75. Snapping moves a3 to its row's centre; nobody present: -1 and
    a3 unchanged."""
    a3 = np.array([-0.6, 0.0, 0.99, 1.0, 7.0, 0.3])
    count = np.array([4, 4, 4, 4, 4, 0])
    np.testing.assert_array_equal(user_row(a3, count), [0, 2, 3, 3, 3, -1])
    np.testing.assert_allclose(snap_user_component(a3, count), [-0.75, 0.25, 0.75, 0.75, 0.75, 0.3])
    assert row_centre(2, 4) == 0.25


def test_encode_decode_round_trip():
    a = encode_action(np.array([0.0, 45.0, 90.0]), np.array([0.0, math.pi / 2, 1.5 * math.pi]),
                      np.array([0, 1, 2]), np.array([3, 3, 3]), 90.0)
    np.testing.assert_allclose(a[:, 0], [-1.0, 0.0, 1.0])
    np.testing.assert_allclose(a[:, 1], [-1.0, -0.5, 0.5])
    for x, (d, phi) in zip(a, [(0.0, 0.0), (45.0, math.pi / 2), (90.0, 1.5 * math.pi)], strict=True):
        got = decode_action(x, 3, PAPER)
        assert got[0] == pytest.approx(d) and got[1] == pytest.approx(phi)
