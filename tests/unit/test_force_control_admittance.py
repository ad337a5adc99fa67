"""Admittance law: deadband, low-pass, velocity gain, speed cap, parameter validation."""

import numpy as np
import pytest

from services.common.errors import ConfigError
from services.force_control.admittance import Admittance, AdmittanceParams, deadband


def test_deadband_is_continuous():
    assert np.all(deadband(np.array([0.3, 0.0, 0.0]), 0.5) == 0)
    out = deadband(np.array([3.0, 4.0, 0.0]), 1.0)
    assert np.allclose(out, [2.4, 3.2, 0.0])


def test_offset_follows_force_at_gain():
    adm = Admittance(AdmittanceParams(k_f=0.03, deadband_n=0.5, smoothing=1.0), enabled=True)
    f = np.array([10.0, 0.0, 0.0])
    for _ in range(240):
        adm.update(f, np.zeros(3), 1 / 240)
    assert np.allclose(adm.offset_p, [0.03 * 9.5, 0, 0], atol=1e-9)
    assert np.allclose(adm.offset_rv, 0)


def test_below_deadband_no_motion_and_filter_smooths():
    adm = Admittance(AdmittanceParams(smoothing=0.2), enabled=True)
    rng = np.random.default_rng(0)
    for _ in range(2400):
        changed = adm.update(rng.normal(0, 0.3, 3), rng.normal(0, 0.01, 3), 1 / 240)
    assert not changed
    assert np.linalg.norm(adm.offset_p) < 1e-3
    adm.clear_offset()
    assert not adm.offset_p.any()


def test_speed_cap_and_torque_rotates():
    P = AdmittanceParams(k_f=0.5, max_speed=0.1, smoothing=1.0, k_m=1.0, deadband_nm=0.0)
    adm = Admittance(P, enabled=True)
    adm.update(np.array([0.0, 0.0, 30.0]), np.array([0.0, 0.0, 0.5]), 1.0)
    assert np.isclose(np.linalg.norm(adm.offset_p), 0.1)
    assert np.allclose(adm.offset_rv, [0, 0, 0.5])


@pytest.mark.parametrize("field,value", [("k_f", -1.0), ("smoothing", 0.0), ("k_m", float("nan")),
                                         ("deadband_n", "x")])
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ConfigError) as err:
        AdmittanceParams(**{field: value})
    assert err.value.field == field
