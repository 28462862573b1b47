"""Eqs. (1)-(7) against numbers worked by hand (math module, not the code under test)."""

import math

import numpy as np
import pytest

from sim import channel as ch

C = 299_792_458.0


def test_elevation_is_degrees_and_exact_overhead():
    assert ch.elevation_deg(100.0, 100.0) == pytest.approx(45.0)
    assert ch.elevation_deg(0.0, 50.0) == pytest.approx(90.0)
    # asin(h/d) with d the 3-D distance, as the paper writes it
    assert ch.elevation_deg(300.0, 100.0) == pytest.approx(
        math.degrees(math.asin(100 / math.hypot(300, 100)))
    )
    # a radians slip would give 0.785
    assert ch.elevation_deg(100.0, 100.0) > 1.0


def test_los_probability_urban_by_hand():
    # 1 / (1 + 11.95 exp(-0.14 (45 - 11.95)))
    by_hand = 1.0 / (1.0 + 11.95 * math.exp(-0.14 * (45.0 - 11.95)))
    assert by_hand == pytest.approx(0.89532, abs=1e-5)
    assert ch.los_probability(45.0, 11.95, 0.14) == pytest.approx(by_hand, rel=1e-12)
    # theta must be in degrees: feeding radians gives a very different (wrong) value
    assert ch.los_probability(math.radians(45.0), 11.95, 0.14) < 0.2


def test_path_losses_and_mean_are_linear():
    d = math.hypot(100.0, 100.0)
    fs = (4 * math.pi * 2e9 * d / C) ** 2
    assert 10 * math.log10(fs) == pytest.approx(81.48, abs=0.01)
    l_los = ch.path_loss_los(d, 2e9, 3.0)
    l_nlos = ch.path_loss_nlos(d, 2e9, 23.0)
    assert l_los == pytest.approx(fs * 10**0.3)
    assert l_nlos == pytest.approx(fs * 10**2.3)
    p = 0.89532
    mean = ch.mean_path_loss(p, l_los, l_nlos)
    assert mean == pytest.approx(p * fs * 10**0.3 + (1 - p) * fs * 10**2.3)
    assert 10 * math.log10(mean) == pytest.approx(95.03, abs=0.01)
    # averaging in dB (the unit trap) would give about 86.6 dB
    db_avg = p * 10 * math.log10(l_los) + (1 - p) * 10 * math.log10(l_nlos)
    assert abs(10 * math.log10(mean) - db_avg) > 8


def test_gain_power_rate_by_hand():
    g = ch.channel_gain(10**9.5)
    assert g == pytest.approx(10**-9.5)
    pr = ch.received_power_w(0.1, g)
    assert pr == pytest.approx(0.1 * 10**-9.5)
    noise = ch.noise_power_w(-170.0, 1e6, per_hz=True)
    assert noise == pytest.approx(1e-14)  # -170 dBm/Hz + 60 dB = -110 dBm
    assert ch.noise_power_w(-170.0, 1e6, per_hz=False) == pytest.approx(1e-20)
    snr = pr / 1e-14
    assert ch.rate_bps(1e6, pr, noise) == pytest.approx(1e6 * math.log2(1 + snr))


def test_dbm_watt_traps():
    assert ch.dbm_to_w(30.0) == pytest.approx(1.0)
    assert ch.dbm_to_w(0.0) == pytest.approx(1e-3)
    assert ch.w_to_dbm(0.2) == pytest.approx(23.0103, abs=1e-4)
    assert ch.db_to_linear(3.0) == pytest.approx(1.99526, abs=1e-5)
    assert ch.linear_to_db(100.0) == pytest.approx(20.0)


def test_min_rate_and_check():
    assert ch.min_rate_bps(1e6, 10.0) == pytest.approx(1e6 * math.log2(11.0))
    np.testing.assert_array_equal(ch.meets_min_rate([1e6, 4e6], 3.459e6), [False, True])


def test_max_altitude_has_the_square_root():
    f0 = 4 * math.pi * 2e9 / C
    by_hand = math.sqrt(0.2 / (10.0 * f0**2 * 1e-14 * 10**0.3))
    assert by_hand == pytest.approx(11942.5, abs=0.5)
    h = ch.max_altitude_m(
        max_tx_power_w=0.2, min_snr_db=10.0, carrier_hz=2e9, noise_w=1e-14, eta_los_db=3.0
    )
    assert h == pytest.approx(by_hand)
    # at the ceiling the LoS SNR straight below equals Gamma
    snr = 0.2 / (10**0.3 * (f0 * h) ** 2) / 1e-14
    assert 10 * math.log10(snr) == pytest.approx(10.0)


def test_vectorised_shapes():
    r = np.linspace(0, 300, 12).reshape(3, 4)
    assert ch.elevation_deg(r, 100.0).shape == (3, 4)
    assert ch.los_probability(ch.elevation_deg(r, 100.0), 11.95, 0.14).shape == (3, 4)
