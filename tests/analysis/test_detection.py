"""The candidates' detection statistic (discrepancy.detection): its z, its inverse, its limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gear_rattle_analysis.discrepancy.detection import Detection, systematic_reaching, wilson_interval
from gear_rattle_analysis.discrepancy.servo_tracking import drive_departures
from gear_rattle_analysis.discrepancy.thresholds import DETECTION_Z


def test_z_adds_own_and_systematic_errors_in_quadrature():
    d = Detection(0.05, 0.03, 0.04, "1", DETECTION_Z)
    assert d.z == pytest.approx(0.05 / 0.05)
    assert not d.significant
    assert d.limit == pytest.approx(DETECTION_Z * 0.05)


def test_precise_measurement_is_limited_by_the_systematic_error_alone():
    # the flat-limit failure: a 3.5 % damping change measured to 0.01 % must be significant when the
    # calibrated systematic error is well under a quarter of it
    precise = Detection(0.035, 1e-4, 0.002, "1", DETECTION_Z)
    assert precise.significant and precise.z == pytest.approx(0.035 / math.hypot(1e-4, 0.002))
    poor = Detection(0.035, 0.02, 0.002, "1", DETECTION_Z)  # the same change measured poorly is not
    assert not poor.significant


def test_one_sided_negative_effect_is_never_significant():
    d = Detection(-0.5, 1e-3, 1e-3, "1", DETECTION_Z)
    assert d.z < 0 and not d.significant
    assert systematic_reaching(-0.5, 1e-3, DETECTION_Z) == 0.0


def test_not_measured_is_not_significant():
    d = Detection(float("nan"), 0.1, 0.1, "rad", DETECTION_Z)
    assert math.isnan(d.z) and not d.significant and d.to_json()["effect"] is None


@pytest.mark.parametrize("power", [1, 2])
@pytest.mark.parametrize("effect, sigma", [(0.01, 1e-4), (0.02, 3e-3), (0.3, 0.05)])
def test_systematic_reaching_inverts_z(power, effect, sigma):
    s = systematic_reaching(effect, sigma, DETECTION_Z, power)
    if s > 0:
        assert Detection(effect, sigma, s, "1", DETECTION_Z, power).z == pytest.approx(DETECTION_Z, rel=1e-9)
        assert Detection(effect, sigma, 0.99 * s, "1", DETECTION_Z, power).significant
    else:  # its own error keeps it under the threshold
        assert not Detection(effect, sigma, 0.0, "1", DETECTION_Z, power).significant


def test_power_two_is_the_chi_square_z_without_a_systematic_error():
    # runs of equal noise s: z = (chi2 - 2n) / sqrt(4n) with chi2 = sum |D|^2 / s^2
    rng = np.random.default_rng(3)
    n, s = 40, 0.002
    d = np.abs(rng.normal(0.01, s, n) + 1j * rng.normal(0.0, s, n))
    chi2 = float(np.sum((d / s) ** 2))
    mean_square = float(np.mean(d ** 2 - 2 * s * s))
    noise = math.sqrt(2.0 * math.sqrt(s ** 4 / n))
    z = Detection(math.sqrt(mean_square), noise, 0.0, "1", DETECTION_Z, 2).z
    assert z == pytest.approx((chi2 - 2 * n) / math.sqrt(4 * n), rel=1e-9)


def test_power_two_z_of_pure_noise_is_about_standard_normal():
    rng = np.random.default_rng(11)
    n, s = 30, 1e-3
    zs = []
    for _ in range(2000):
        d = np.abs(rng.normal(0, s, n) + 1j * rng.normal(0, s, n))
        ms = float(np.mean(d ** 2 - 2 * s * s))
        zs.append(Detection(math.copysign(math.sqrt(abs(ms)), ms), math.sqrt(2 * math.sqrt(s ** 4 / n)), 0.0, "1",
                            DETECTION_Z, 2).z)
    zs = np.array(zs)
    assert abs(zs.mean()) < 0.1 and 0.85 < zs.std() < 1.15
    assert np.mean(zs > DETECTION_Z) < 0.005


class _Tracking:
    def __init__(self, phasors, sigma):
        self.phasors = np.array(phasors, dtype=complex)
        self.phasor_sigma_rad = np.array(sigma, dtype=float)


class _Run:
    def __init__(self, eps, phase):
        self.eps_rad, self.phase_rad = eps, phase


class _Analysis:
    def __init__(self, eps, phase, phasors, sigma):
        self.run, self.tracking = _Run(eps, phase), _Tracking(phasors, sigma)


def test_drive_departures_find_a_second_harmonic_and_not_a_faithful_drive():
    eps, sd = 0.45, 2e-5
    runs = []
    for phase in np.linspace(0, 6, 8):
        command = eps * np.exp(1j * phase)
        runs.append(_Analysis(eps, phase, [command, 0.02 * eps * np.exp(2j * phase) / 4.0, 0j], [sd, sd, sd]))
    h = {d.harmonic: d for d in drive_departures(runs)}
    assert h[2].significant and h[2].departure == pytest.approx(0.02, rel=0.01)  # k^2 |D_2| / eps
    assert not h[1].significant and not h[3].significant


def test_wilson_interval_matches_published_values():
    # Newcombe (1998), Table I: 0/10 -> 0 to 0.2775; 1/29 -> 0.0061 to 0.1718
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(1, 29) == pytest.approx((0.0061, 0.1718), abs=1e-4)
