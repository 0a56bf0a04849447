"""What every controller axis shares (``control.axis``): the input screening, for AFC and PID."""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.control.afc import AfcAxis
from trms_afc.control.afc import AfcTwoAxisController
from trms_afc.control.axis import rotor_lead_step
from trms_afc.control.pid import PidAxis
from trms_afc.control.pid import PidAxisGains
from trms_afc.control.pid import PidTwoAxisController

DT = 0.01
REF = (0.1, 0.0, 0.0)
AXES = {
    'afc': (lambda: AfcAxis(), lambda axis, terms: math.isfinite(terms.s)),
    'pid': (lambda: PidAxis(PidAxisGains(kp=2.0, ki=0.5, kd=0.1)),
            lambda axis, terms: math.isfinite(axis.integral)),
}


def settled(kind: str):
    """Return an axis of ``kind`` after ten good steps."""
    axis = AXES[kind][0]()
    for _ in range(10):
        axis.step(0.0, REF, DT)
    return axis


@pytest.mark.parametrize('kind', AXES)
def test_nan_angle_output_is_finite_and_within_limits(kind):
    axis = settled(kind)
    terms = axis.step(math.nan, REF, DT)
    assert math.isfinite(terms.u)
    assert abs(terms.u) <= axis.u_limit


@pytest.mark.parametrize('kind', AXES)
def test_controller_recovers_after_one_nan_angle(kind):
    axis = settled(kind)
    axis.step(math.nan, REF, DT)
    for _ in range(10):
        terms = axis.step(0.0, REF, DT)
    # A positive error must again give a positive, finite command (not 0 V for ever).
    assert AXES[kind][1](axis, terms)
    assert terms.u > 0.0


def _drive(ctrl, steps: int = 400):
    """Step ``ctrl`` through references, a NaN, live gains, a lower limit and a freeze."""
    out = []
    gains = ctrl.axes[0].gains
    for k in range(steps):
        t = k * DT
        pitch = 0.05 * math.sin(t) if k != 37 else math.nan
        ref_pitch = (0.1 * math.sin(0.5 * t), 0.05 * math.cos(0.5 * t), 0.0)
        ref_yaw = (0.3, 0.0, 0.0)
        if k == 100:
            ctrl.set_u_limit(1.0)
        if k == 150:
            if isinstance(gains, PidAxisGains):
                ctrl.axes[0].set_gains(PidAxisGains(kp=3.0, ki=1.0, kd=0.2,
                                                    derivative_cutoff_hz=9.0))
            else:
                ctrl.axes[0].set_gains(replace(gains, observer_bandwidth=12.0, gamma=9.0))
        if k == 200:
            ctrl.freeze(True)
        if k == 260:
            ctrl.freeze(False)
        if k == 300:
            ctrl.reset()
        u, terms = ctrl.step(pitch, 0.2 * math.cos(t), ref_pitch, ref_yaw, DT)
        out.append((u, terms[0], terms[1]))
    return out, [axis.rejected_inputs for axis in ctrl.axes]


@pytest.mark.parametrize('kind', ('afc', 'pid'))
def test_one_rig_pair_step_equals_each_axis_on_its_own(kind):
    make = {'afc': AfcTwoAxisController, 'pid': PidTwoAxisController}[kind]
    paired = make()
    alone = make()
    alone._pair = None        # each axis through its own ``advance``
    assert paired._pair is not None
    got, got_rejected = _drive(paired)
    want, want_rejected = _drive(alone)
    assert got == want
    assert got_rejected == want_rejected == [1, 0]
    assert max(abs(u) for (u_main, u_tail), _, _ in got[100:] for u in (u_main, u_tail)) <= 1.0


@pytest.mark.parametrize('kind', ('afc', 'pid'))
def test_lanes_controller_steps_each_axis(kind):
    make = {'afc': AfcTwoAxisController, 'pid': PidTwoAxisController}[kind]
    assert make(lanes=3)._pair is None


def _lead_response(lead, lead_filter, dts, u=1.0):
    lagged = np.zeros(1)
    return np.array([rotor_lead_step(u, lagged, 0, lead, lead_filter, dt) for dt in dts])


def test_rotor_lead_is_the_lead_lag_of_its_time_constants():
    # Step response of (1 + T p)/(1 + Tf p): 1 + (T/Tf - 1) exp(-t/Tf).
    lead, lead_filter, dt = 0.3, 0.1, 1e-4
    y = _lead_response(lead, lead_filter, np.full(5000, dt))
    t = dt * np.arange(5000)
    exact = 1.0 + (lead / lead_filter - 1.0) * np.exp(-t / lead_filter)
    assert y[0] == pytest.approx(lead / lead_filter)
    np.testing.assert_allclose(y, exact, atol=2e-3)


def test_rotor_lead_settles_on_its_input_whatever_the_tick_times():
    rng = np.random.default_rng(3)
    dts = rng.uniform(0.0, 0.02, 2000)
    dts[::50] = 0.3                       # skipped ticks
    y = _lead_response(0.3, 0.1, dts, u=1.7)
    assert y[-1] == pytest.approx(1.7, abs=1e-9)


def test_rotor_lead_keeps_its_state_on_a_non_finite_command():
    lagged = np.array([0.8])
    assert math.isnan(rotor_lead_step(math.nan, lagged, 0, 0.3, 0.1, DT))
    assert lagged[0] == 0.8
