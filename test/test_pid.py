"""Check the PID baseline: each term alone, anti-windup, limits, gains and NaN handling."""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.control import pid
from trms_afc.control.axis import rotor_lead_step
from trms_afc.control.controllers import make_controller
from trms_afc.control.pid import PidAxis
from trms_afc.control.pid import PidAxisGains

DT = 0.01


def test_proportional_only():
    axis = PidAxis(PidAxisGains(kp=2.0, ki=0.0, kd=0.0))
    assert axis.step(0.0, (0.1, 0.0, 0.0), DT).u == pytest.approx(0.2)
    assert axis.step(0.3, (0.1, 0.0, 0.0), DT).u == pytest.approx(-0.4)
    terms = axis.step(0.05, (0.1, 0.0, 0.0), DT)
    assert terms.u_p == pytest.approx(0.1)
    assert terms.e == pytest.approx(0.05)


def test_integral_only_ramps_linearly():
    ki = 0.5
    e = 0.2
    axis = PidAxis(PidAxisGains(kp=0.0, ki=ki, kd=0.0))
    us = []
    for n in range(1, 51):
        terms = axis.step(0.0, (e, 0.0, 0.0), DT)
        us.append(terms.u)
        assert axis.integral == pytest.approx(n * e * DT)
        assert terms.u_i == pytest.approx(ki * n * e * DT)
    np.testing.assert_allclose(np.diff(us), ki * e * DT)
    assert us[0] == 0.0                    # integral state starts at zero


def test_derivative_of_measured_rate():
    kd = 1.5
    axis = PidAxis(PidAxisGains(kp=0.0, ki=0.0, kd=kd, derivative_cutoff_hz=5.0))
    for k in range(200):                  # 2 s, filter time constant 32 ms
        terms = axis.step(0.4 * k * DT, (0.0, 0.0, 0.0), DT)
    assert terms.de == pytest.approx(-0.4, rel=1e-6)
    assert terms.u == pytest.approx(-kd * 0.4, rel=1e-6)


def test_derivative_uses_reference_rate_and_has_no_kick():
    kd = 1.5
    axis = PidAxis(PidAxisGains(kp=0.0, ki=0.0, kd=kd))
    assert axis.step(0.0, (0.0, 0.3, 0.0), DT).u == pytest.approx(kd * 0.3)
    # A reference step (r jumps, r' = 0) gives no derivative term.
    assert axis.step(0.0, (1.0, 0.0, 0.0), DT).u_d == 0.0


def test_anti_windup_stops_integration_in_saturation():
    axis = PidAxis(PidAxisGains(kp=10.0, ki=1.0, kd=0.0), u_limit=2.5)
    for _ in range(100):
        terms = axis.step(0.0, (1.0, 0.0, 0.0), DT)   # asks for 10 V
        assert terms.saturated
        assert terms.u == 2.5
    assert axis.integral == 0.0
    axis = PidAxis(PidAxisGains(kp=10.0, ki=1.0, kd=0.0), u_limit=2.5)
    for _ in range(100):
        axis.step(0.0, (-1.0, 0.0, 0.0), DT)
    assert axis.integral == 0.0


def test_integration_continues_when_error_pulls_out_of_saturation():
    axis = PidAxis(PidAxisGains(kp=0.0, ki=1.0, kd=0.0), u_limit=2.5)
    axis.integral = 10.0                  # 10 V: saturated high
    terms = axis.step(0.1, (0.0, 0.0, 0.0), DT)       # e < 0 asks for less
    assert terms.saturated
    assert axis.integral == pytest.approx(10.0 - 0.1 * DT)
    terms = axis.step(-0.1, (0.0, 0.0, 0.0), DT)      # e > 0 asks for more: frozen
    assert axis.integral == pytest.approx(10.0 - 0.1 * DT)


@pytest.mark.parametrize('share, integrates', ((1.0, False), (0.6, False), (0.4, True),
                                               (0.0, True)))
def test_a_command_saturated_by_u_p_stops_the_integral_by_its_share(share, integrates):
    axis = PidAxis(PidAxisGains(kp=4.0, ki=1.0, kd=0.0, windup_share=share), u_limit=2.5)
    axis.integral = 0.5                   # u_i = 0.5 V; u_p = 4 V: u_raw = 4.5 V
    terms = axis.step(0.0, (1.0, 0.0, 0.0), DT)
    assert terms.saturated and terms.u == 2.5
    # share * 4.5 + (1 - share) * 0.5 is past 2.5 V for share > 0.5.
    assert axis.integral == pytest.approx(0.5 + DT if integrates else 0.5)


@pytest.mark.parametrize('share', (0.0, 0.5, 1.0))
def test_an_integral_term_past_the_limit_stops_the_integral_at_any_share(share):
    axis = PidAxis(PidAxisGains(kp=0.0, ki=1.0, kd=0.0, windup_share=share), u_limit=2.5)
    axis.integral = 3.0                   # u_i = 3 V alone past 2.5 V
    axis.step(0.0, (0.2, 0.0, 0.0), DT)   # e > 0 asks for more: frozen
    assert axis.integral == 3.0
    axis.step(0.0, (-0.2, 0.0, 0.0), DT)  # e < 0 asks for less: integrates
    assert axis.integral == pytest.approx(3.0 - 0.2 * DT)


def test_validate_rejects_a_windup_share_above_the_whole_command():
    with pytest.raises(ValueError, match='windup_share = 1.5 is above its maximum 1.0'):
        PidAxisGains(windup_share=1.5).validate('pitch')


@pytest.mark.parametrize('u_limit', (2.5, 0.5))
def test_output_within_limits(u_limit):
    rng = np.random.default_rng(3)
    axis = PidAxis(PidAxisGains(kp=50.0, ki=20.0, kd=10.0), u_limit=u_limit)
    for _ in range(300):
        angle = float(rng.uniform(-10.0, 10.0))
        ref = tuple(float(v) for v in rng.uniform(-10.0, 10.0, 3))
        terms = axis.step(angle, ref, float(rng.uniform(1e-3, 5e-2)))
        assert abs(terms.u) <= u_limit


def test_freeze_and_reset():
    ctrl = make_controller('pid', pid.PidGains(pitch=PidAxisGains(), yaw=PidAxisGains()))
    assert ctrl.kind == 'pid'
    ctrl.freeze(True)
    for _ in range(20):
        ctrl.step(0.0, 0.0, (0.1, 0.0, 0.0), (0.1, 0.0, 0.0), DT)
    assert all(axis.integral == 0.0 for axis in ctrl.axes)
    ctrl.freeze(False)
    for _ in range(20):
        ctrl.step(0.0, 0.0, (0.1, 0.0, 0.0), (0.1, 0.0, 0.0), DT)
    assert all(axis.integral > 0.0 for axis in ctrl.axes)
    ctrl.reset()
    assert all(axis.integral == 0.0 for axis in ctrl.axes)
    assert all(axis.rate.rate == 0.0 for axis in ctrl.axes)


@pytest.mark.parametrize('name', ('kp', 'ki', 'kd', 'derivative_cutoff_hz', 'windup_share',
                                  'rotor_lead'))
def test_validate_rejects_bad_gains(name):
    for bad in (-1.0, math.nan, math.inf):
        gains = replace(PidAxisGains(), **{name: bad})
        with pytest.raises(ValueError, match=f'yaw.{name}'):
            gains.validate('yaw')
        with pytest.raises(ValueError, match=name):
            PidAxis(gains)
    if name == 'derivative_cutoff_hz':
        with pytest.raises(ValueError, match=name):
            replace(PidAxisGains(), **{name: 0.0}).validate()
    else:
        replace(PidAxisGains(), **{name: 0.0}).validate()


def test_rotor_lead_off_leaves_the_pid_as_it_was():
    plain = PidAxis(PidAxisGains(kp=3.0, ki=1.0, kd=0.5))
    leadless = PidAxis(PidAxisGains(kp=3.0, ki=1.0, kd=0.5, rotor_lead=0.0,
                                    rotor_lead_filter=0.3))
    for k in range(50):
        ref = (0.2 * math.sin(0.1 * k), 0.0, 0.0)
        a, b = plain.step(0.01 * k, ref, DT), leadless.step(0.01 * k, ref, DT)
        assert a.u == b.u and b.u_lead == 0.0


def test_rotor_lead_passes_the_command_through_the_lead_lag():
    lead, lead_filter = 0.3, 0.1
    axis = PidAxis(PidAxisGains(kp=2.0, ki=0.0, kd=0.0, rotor_lead=lead,
                                rotor_lead_filter=lead_filter), u_limit=100.0)
    lagged = np.zeros(1)
    for k in range(200):
        step = axis.step(0.0, (0.5, 0.0, 0.0), DT)    # u_p = 1 V throughout
        expected = rotor_lead_step(1.0, lagged, 0, lead, lead_filter, DT)
        assert step.u == pytest.approx(expected, rel=1e-12)
        assert step.u == pytest.approx(step.u_p + step.u_lead, rel=1e-12)
    assert step.u == pytest.approx(1.0, abs=1e-6)   # the lead-lag passes steady commands
    axis.reset()     # the lead-lag starts again from rest: its high-frequency gain at once
    assert axis.step(0.0, (0.5, 0.0, 0.0), DT).u == pytest.approx(lead / lead_filter)


def test_the_lead_transient_counts_toward_the_anti_windup_by_its_share():
    # u_p = 1 V, amplified 3x at first by the lead: past a 2.5 V limit only with the lead.
    gains = PidAxisGains(kp=2.0, ki=1.0, kd=0.0, rotor_lead=0.3, rotor_lead_filter=0.1)
    whole = PidAxis(replace(gains, windup_share=1.0), u_limit=2.5)
    integral_alone = PidAxis(replace(gains, windup_share=0.0), u_limit=2.5)
    whole.step(0.0, (0.5, 0.0, 0.0), DT)
    integral_alone.step(0.0, (0.5, 0.0, 0.0), DT)
    assert whole.integral == 0.0
    assert integral_alone.integral == pytest.approx(0.5 * DT)


def test_shipped_gains_are_valid():
    gains = pid.default_gains()
    gains.pitch.validate('pitch')
    gains.yaw.validate('yaw')


def test_lanes_pid_equals_one_pid_per_lane():
    gains = pid.default_gains().pitch
    batch = PidAxis(gains, lanes=3)
    singles = [PidAxis(gains) for _ in range(3)]
    for k in range(300):
        angle = 0.1 * np.sin(0.02 * k + np.arange(3))
        if k == 100:
            angle[2] = math.nan                      # held in lane 2 only
        ref = (0.3, 0.01, 0.0)
        terms = batch.step(angle, ref, DT)
        for i, axis in enumerate(singles):
            one = axis.step(float(angle[i]), ref, DT)
            assert terms.u[i] == pytest.approx(one.u, rel=1e-12, abs=1e-15)
    assert batch.rejected_inputs == 1
    np.testing.assert_allclose(batch.integral, [a.integral for a in singles], rtol=1e-12)


def test_without_lead_switches_off_only_the_lead():
    shipped = pid.default_gains()
    plain = pid.without_lead(shipped)
    for axis in ('pitch', 'yaw'):
        assert getattr(plain, axis).rotor_lead == 0.0
        assert replace(getattr(plain, axis), rotor_lead=getattr(shipped, axis).rotor_lead) \
            == getattr(shipped, axis)
