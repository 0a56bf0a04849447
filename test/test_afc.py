"""
Check the AFC axis: fuzzy basis, adaptive laws (48)-(53), anti-windup, limits and gains.

On the first step of a fresh axis the observer returns (angle, 0, 0), so e' = r' and
e'' = r'': s is then known by hand, s = r'' + 2*lambda*r' + lambda^2*(r - angle).
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.control import afc
from trms_afc.control.afc import AfcAxis
from trms_afc.control.afc import AfcAxisGains
from trms_afc.control.afc import fuzzy_basis
from trms_afc.control.controllers import make_controller

DT = 2e-3


def _s(gains, angle, ref):
    return ref[2] + 2.0 * gains.lam * ref[1] + gains.lam ** 2 * (ref[0] - angle)


@pytest.mark.parametrize('e', (-1e6, -3.0, -0.5, -0.2, 0.0, 0.13, 0.5, 2.0, 1e6, math.inf))
@pytest.mark.parametrize('de', (-1e9, -1.0, -0.3, 0.0, 0.7, 1.0, 50.0, -math.inf))
def test_fuzzy_basis_is_a_partition_of_unity(e, de):
    xi = fuzzy_basis(e, de, 0.5, 1.0)
    assert xi.shape == (25,)
    assert np.all(np.isfinite(xi))
    assert np.all(xi >= 0.0)
    assert float(np.sum(xi)) == pytest.approx(1.0, abs=1e-12)


def test_fuzzy_basis_peaks_at_rule_centres():
    # Rule (i, j) of NB..PB on e and e' sits at index 5*i + j.
    centres = (-1.0, -0.5, 0.0, 0.5, 1.0)
    for i, ce in enumerate(centres):
        for j, cde in enumerate(centres):
            xi = fuzzy_basis(0.4 * ce, 2.0 * cde, 0.4, 2.0)
            assert int(np.argmax(xi)) == 5 * i + j
    xi = fuzzy_basis(0.0, 0.0, 0.5, 1.0)
    np.testing.assert_allclose(xi, xi.reshape(5, 5).T.ravel())    # symmetric ZE/ZE
    np.testing.assert_allclose(xi, xi[::-1])


def test_initial_states_are_zero():
    axis = AfcAxis()
    assert axis.theta.shape == (25,)
    assert np.all(axis.theta == 0.0)
    assert axis.eps_hat == 0.0
    terms = axis.step(0.0, (0.0, 0.0, 0.0), DT)
    assert terms.u == 0.0


def test_one_step_from_zero_moves_theta_by_dt_gamma_s_xi():
    gains = AfcAxisGains(sigma=0.3, sigma_eps=0.2)
    axis = AfcAxis(gains)
    angle = 0.01
    ref = (0.05, 0.02, 0.01)
    s = _s(gains, angle, ref)
    xi = fuzzy_basis(ref[0] - angle, ref[1], gains.e_scale, gains.de_scale)
    terms = axis.step(angle, ref, DT)
    assert terms.s == pytest.approx(s, rel=1e-12)
    assert terms.e == pytest.approx(ref[0] - angle)
    assert terms.u_a == 0.0
    assert terms.u_r == 0.0
    assert terms.u_p == pytest.approx(gains.beta * s)
    assert terms.u == pytest.approx(gains.beta * s)
    assert not terms.saturated
    np.testing.assert_allclose(axis.theta, DT * gains.gamma * s * xi, rtol=1e-12, atol=0.0)
    th = math.tanh(s / gains.chi)
    assert axis.eps_hat == pytest.approx(DT * gains.eta * s * th, rel=1e-12)


def test_adaptation_step_with_leakage():
    gains = AfcAxisGains(sigma=0.5, sigma_eps=0.4)
    axis = AfcAxis(gains)
    theta0 = np.linspace(-0.3, 0.3, 25)
    axis.theta[:] = theta0
    axis.eps_hat = 0.2
    angle = -0.02
    ref = (0.03, -0.05, 0.02)
    s = _s(gains, angle, ref)
    xi = fuzzy_basis(ref[0] - angle, ref[1], gains.e_scale, gains.de_scale)
    th = math.tanh(s / gains.chi)
    terms = axis.step(angle, ref, DT)
    assert terms.u_a == pytest.approx(float(theta0 @ xi))
    assert terms.u_r == pytest.approx(0.2 * th)
    assert terms.u == pytest.approx(float(theta0 @ xi) + 0.2 * th + gains.beta * s)
    expected = theta0 + DT * (gains.gamma * s * xi - gains.sigma * theta0)
    np.testing.assert_allclose(axis.theta, expected, rtol=1e-12, atol=1e-15)
    expected_eps = 0.2 + DT * (gains.eta * s * th - gains.sigma_eps * 0.2)
    assert axis.eps_hat == pytest.approx(expected_eps, rel=1e-12)


def test_pure_leakage_when_s_is_zero():
    gains = AfcAxisGains(sigma=0.5, sigma_eps=0.4)
    axis = AfcAxis(gains)
    axis.theta[:] = 1.0
    axis.eps_hat = 1.0
    axis.step(0.0, (0.0, 0.0, 0.0), DT)
    np.testing.assert_allclose(axis.theta, 1.0 - DT * 0.5)
    assert axis.eps_hat == pytest.approx(1.0 - DT * 0.4)


def test_eps_hat_stays_in_bounds():
    gains = AfcAxisGains(eta=1000.0, eps_max=2.5, gamma=0.0)
    axis = AfcAxis(gains, u_limit=1e9)
    values = []
    for _ in range(50):
        axis.step(0.0, (0.5, 0.0, 0.0), 0.01)
        values.append(axis.eps_hat)
    assert max(values) == pytest.approx(2.5)
    assert min(values) >= 0.0
    assert all(b >= a for a, b in zip(values, values[1:]))    # eta*s*tanh(s/chi) >= 0
    # A huge leakage step can't push it below zero.
    axis = AfcAxis(AfcAxisGains(sigma_eps=0.05))
    axis.eps_hat = 1.0
    axis.step(0.0, (0.0, 0.0, 0.0), 100.0)
    assert axis.eps_hat == 0.0


def test_theta_projection_bound():
    gains = AfcAxisGains(theta_max=5.0)
    axis = AfcAxis(gains, u_limit=1e9)
    axis.theta[:] = 10.0
    axis.step(0.0, (0.1, 0.0, 0.0), DT)
    assert float(np.linalg.norm(axis.theta)) == pytest.approx(5.0)
    for _ in range(200):
        axis.step(0.0, (1.0, 0.0, 0.0), 0.05)
        assert float(np.linalg.norm(axis.theta)) <= 5.0 * (1.0 + 1e-12)


@pytest.mark.parametrize('share', (0.0, 0.5, 1.0))
def test_conditional_adaptation_freezes_gradient_when_the_adaptive_part_winds(share):
    gains = AfcAxisGains(lam=2.0, beta=1.0, sigma=0.5, sigma_eps=0.4, windup_share=share)
    axis = AfcAxis(gains, u_limit=2.5)
    theta0 = np.full(25, 3.0)              # u_a = 3.0: the adaptive part alone past 2.5 V
    axis.theta[:] = theta0
    axis.eps_hat = 0.3
    ref = (1.0, 0.0, 0.0)                  # s = lambda^2 = 4 > 0 asks for more
    terms = axis.step(0.0, ref, DT)
    assert terms.s > 0.0
    assert terms.u_a + terms.u_r > 2.5
    assert terms.u == 2.5
    np.testing.assert_allclose(axis.theta, theta0 * (1.0 - DT * gains.sigma))
    assert axis.eps_hat == pytest.approx(0.3 * (1.0 - DT * gains.sigma_eps))
    # Same in the negative direction.
    axis = AfcAxis(gains, u_limit=2.5)
    axis.theta[:] = -theta0
    terms = axis.step(0.0, (-1.0, 0.0, 0.0), DT)
    assert terms.u == -2.5
    np.testing.assert_allclose(axis.theta, -theta0 * (1.0 - DT * gains.sigma))


@pytest.mark.parametrize('share, learns', ((1.0, False), (0.6, False), (0.4, True), (0.0, True)))
def test_a_command_saturated_by_u_p_stops_the_adaptation_by_its_share(share, learns):
    gains = AfcAxisGains(lam=2.0, beta=1.0, sigma=0.5, sigma_eps=0.4, windup_share=share)
    axis = AfcAxis(gains, u_limit=2.5)
    theta0 = np.full(25, 0.1)              # u_a = 0.1, u_r <= 0.3: well inside 2.5 V
    axis.theta[:] = theta0
    axis.eps_hat = 0.3
    angle = 0.0
    ref = (1.0, 0.0, 0.0)     # u_p = beta * s = 4 V: u_raw = 4.4 V, u_a + u_r = 0.4 V
    s = _s(gains, angle, ref)
    xi = fuzzy_basis(ref[0] - angle, ref[1], gains.e_scale, gains.de_scale)
    terms = axis.step(angle, ref, DT)
    assert terms.saturated
    assert terms.u == 2.5
    assert abs(terms.u_a + terms.u_r) < 2.5
    grow = 1.0 if learns else 0.0
    expected = theta0 + DT * (grow * gains.gamma * s * xi - gains.sigma * theta0)
    np.testing.assert_allclose(axis.theta, expected, rtol=1e-12)
    eps = 0.3 + DT * (grow * gains.eta * s * math.tanh(s / gains.chi)
                      - gains.sigma_eps * 0.3)
    assert axis.eps_hat == pytest.approx(min(eps, gains.eps_max), rel=1e-12)


def test_adaptation_continues_when_s_pulls_out_of_saturation():
    gains = AfcAxisGains(lam=2.0, beta=0.5, sigma=0.5)
    axis = AfcAxis(gains, u_limit=2.5)
    theta0 = np.full(25, 3.5)              # u_a = 3.5: saturated high
    axis.theta[:] = theta0
    angle = 0.0
    ref = (-0.01, 0.0, 0.0)                # s < 0 asks for less
    s = _s(gains, angle, ref)
    xi = fuzzy_basis(ref[0] - angle, ref[1], gains.e_scale, gains.de_scale)
    terms = axis.step(angle, ref, DT)
    assert s < 0.0
    assert terms.saturated
    assert terms.u == 2.5
    expected = theta0 + DT * (gains.gamma * s * xi - gains.sigma * theta0)
    np.testing.assert_allclose(axis.theta, expected, rtol=1e-12)


def _plain_gains():
    return afc.AfcGains(pitch=AfcAxisGains(), yaw=AfcAxisGains())


def test_frozen_axis_does_not_adapt():
    ctrl = make_controller('afc', _plain_gains())
    ctrl.freeze(True)
    for _ in range(50):
        ctrl.step(0.0, 0.0, (0.2, 0.0, 0.0), (-0.1, 0.0, 0.0), DT)
    for axis in ctrl.axes:
        assert np.all(axis.theta == 0.0)
        assert axis.eps_hat == 0.0
    ctrl.freeze(False)
    (u_main, u_tail), _ = ctrl.step(0.0, 0.0, (0.2, 0.0, 0.0), (-0.1, 0.0, 0.0), DT)
    assert abs(u_main) < 2.5 and abs(u_tail) < 2.5
    assert all(np.any(axis.theta != 0.0) for axis in ctrl.axes)


def test_reset_zeroes_states():
    axis = AfcAxis()
    for _ in range(100):
        axis.step(0.0, (0.3, 0.1, 0.0), DT)
    assert np.any(axis.theta != 0.0)
    assert axis.eps_hat > 0.0
    axis.reset()
    assert np.all(axis.theta == 0.0)
    assert axis.eps_hat == 0.0
    assert axis.observer.state is None


@pytest.mark.parametrize('name', ('gamma', 'sigma', 'eta', 'sigma_eps', 'beta', 'lam', 'chi',
                                  'e_scale', 'de_scale', 'theta_max', 'eps_max',
                                  'observer_bandwidth', 'rotor_lead', 'rotor_lead_filter',
                                  'windup_share'))
def test_validate_rejects_negative_and_nan_gains(name):
    for bad in (-1.0, math.nan, math.inf):
        gains = replace(AfcAxisGains(), **{name: bad})
        with pytest.raises(ValueError, match=f'pitch.{name}'):
            gains.validate('pitch')
        with pytest.raises(ValueError, match=name):
            AfcAxis(gains)


def test_validate_rejects_a_windup_share_above_the_whole_command():
    with pytest.raises(ValueError, match='pitch.windup_share = 1.5 is above its maximum 1.0'):
        AfcAxisGains(windup_share=1.5).validate('pitch')


def test_validate_zero_allowed_only_for_switchable_gains():
    for name in afc.NON_NEGATIVE:
        replace(AfcAxisGains(), **{name: 0.0}).validate()
    for name in ('lam', 'chi', 'e_scale', 'de_scale', 'observer_bandwidth',
                 'rotor_lead_filter'):
        with pytest.raises(ValueError, match=name):
            replace(AfcAxisGains(), **{name: 0.0}).validate()


def test_set_gains_validates_and_restarts_observer():
    axis = AfcAxis()
    axis.step(0.1, (0.0, 0.0, 0.0), DT)
    with pytest.raises(ValueError, match='chi'):
        axis.set_gains(AfcAxisGains(chi=-1.0))
    assert axis.gains.chi == AfcAxisGains().chi
    axis.set_gains(AfcAxisGains(observer_bandwidth=30.0))
    assert axis.observer.bandwidth == 30.0
    assert axis.observer.state is None


@pytest.mark.parametrize('u_limit', (2.5, 1.0))
@pytest.mark.parametrize('rotor_lead', (0.0, 2.0))
def test_output_never_exceeds_limit(u_limit, rotor_lead):
    rng = np.random.default_rng(7)
    axis = AfcAxis(AfcAxisGains(gamma=500.0, eta=50.0, beta=20.0, rotor_lead=rotor_lead,
                                rotor_lead_filter=0.01), u_limit=u_limit)
    for _ in range(300):
        angle = float(rng.uniform(-1e3, 1e3))
        ref = tuple(float(v) for v in rng.uniform(-1e3, 1e3, 3))
        terms = axis.step(angle, ref, float(rng.uniform(1e-3, 5e-2)))
        assert math.isfinite(terms.u)
        assert abs(terms.u) <= u_limit
    assert np.all(np.isfinite(axis.theta))


def test_nan_angle_does_not_corrupt_adaptive_states():
    axis = AfcAxis(AfcAxisGains(rotor_lead=0.3))
    for _ in range(10):
        axis.step(0.0, (0.1, 0.0, 0.0), DT)
    axis.step(math.nan, (0.1, 0.0, 0.0), DT)
    assert np.all(np.isfinite(axis.theta))
    assert math.isfinite(axis.eps_hat)
    assert math.isfinite(axis.step(0.0, (0.1, 0.0, 0.0), DT).u_lead)
    assert axis.observer.state is None or all(math.isfinite(v) for v in axis.observer.state)


def test_two_axis_controller_outputs_volts():
    ctrl = make_controller('afc', _plain_gains(), u_limit=2.0)
    assert ctrl.kind == 'afc'
    (u_main, u_tail), (tp, ty) = ctrl.step(0.0, 0.0, (0.1, 0.0, 0.0), (-0.1, 0.0, 0.0), DT)
    assert u_main == tp.u
    assert u_tail == ty.u
    assert u_main > 0.0 > u_tail
    assert ctrl.axes[0].u_limit == 2.0
    ctrl.reset()
    assert all(np.all(axis.theta == 0.0) for axis in ctrl.axes)
    with pytest.raises(ValueError, match='lqr'):
        make_controller('lqr')


def test_shipped_gains_are_valid():
    gains = afc.default_gains()
    gains.pitch.validate('pitch')
    gains.yaw.validate('yaw')
    ctrl = make_controller('afc')
    assert ctrl.axes[0].gains == gains.pitch
    assert ctrl.axes[1].gains == gains.yaw


def _lane_inputs(n, k):
    angle = 0.05 * np.sin(0.01 * k + np.arange(n))
    ref = (0.1 + 0.02 * np.arange(n), np.full(n, 0.01), np.zeros(n))
    return angle, ref


def test_lanes_axis_equals_one_axis_per_lane():
    gains = afc.default_gains().pitch
    n = 4
    batch = AfcAxis(gains, u_limit=2.5, lanes=n)
    singles = [AfcAxis(gains, u_limit=2.5) for _ in range(n)]
    assert batch.theta.shape == (25, n) and batch.eps_hat.shape == (n,)
    for k in range(400):
        angle, ref = _lane_inputs(n, k)
        terms = batch.step(angle, ref, DT)
        for i, axis in enumerate(singles):
            one = axis.step(float(angle[i]), tuple(float(r[i]) for r in ref), DT)
            assert terms.u[i] == pytest.approx(one.u, rel=1e-12, abs=1e-15)
            assert terms.s[i] == pytest.approx(one.s, rel=1e-12, abs=1e-15)
    for i, axis in enumerate(singles):
        np.testing.assert_allclose(batch.theta[:, i], axis.theta, rtol=1e-12, atol=1e-15)
        assert batch.eps_hat[i] == pytest.approx(axis.eps_hat, rel=1e-12, abs=1e-15)
    batch.reset()
    assert np.all(batch.theta == 0.0) and np.all(batch.eps_hat == 0.0)


def test_lanes_axis_holds_only_the_lane_with_a_bad_input():
    gains = afc.default_gains().yaw
    batch = AfcAxis(gains, lanes=3)
    good = AfcAxis(gains)
    for k in range(100):
        angle, ref = _lane_inputs(3, k)
        ref = tuple(np.full(3, r[0]) for r in ref)
        if k == 60:
            theta_before = batch.theta[:, 1].copy()
            last_u = batch.last.u[1]
            angle = angle.copy()
            angle[1] = math.nan
        terms = batch.step(angle, ref, DT)
        one = good.step(float(angle[0]), tuple(float(r[0]) for r in ref), DT)
        assert terms.u[0] == pytest.approx(one.u, rel=1e-12, abs=1e-15)
        if k == 60:
            assert batch.rejected_inputs == 1
            np.testing.assert_array_equal(batch.theta[:, 1], theta_before)
            assert terms.u[1] == last_u
    assert np.all(np.isfinite(batch.theta))


def test_lanes_controller_from_make_controller():
    ctrl = make_controller('afc', lanes=2)
    (u_main, u_tail), (tp, ty) = ctrl.step(np.zeros(2), np.zeros(2), (0.1, 0.0, 0.0),
                                           (-0.1, 0.0, 0.0), DT)
    assert u_main.shape == (2,) and np.all(u_main > 0.0) and np.all(u_tail < 0.0)
    with pytest.raises(ValueError, match='lanes'):
        make_controller('afc', lanes=0)


def test_e_max_bounds_the_error_in_s_only_past_it():
    gains = AfcAxisGains(e_max=0.2, gamma=0.0, eta=0.0)
    inside = AfcAxis(gains)
    paper = AfcAxis(replace(gains, e_max=10.0))
    a = inside.step(0.0, (0.1, 0.0, 0.0), DT)
    b = paper.step(0.0, (0.1, 0.0, 0.0), DT)
    assert a.s == b.s                           # |e| < e_max: the paper's s
    c = inside.step(0.0, (1.0, 0.0, 0.0), DT)
    d = paper.step(0.0, (1.0, 0.0, 0.0), DT)
    assert c.s == pytest.approx(gains.lam ** 2 * 0.2 + (c.dde + 2 * gains.lam * c.de))
    assert d.s > c.s


def test_rotor_lead_off_is_the_paper_controller():
    gains = AfcAxisGains(gamma=3.0, eta=0.5)
    paper, off = AfcAxis(gains), AfcAxis(replace(gains, rotor_lead_filter=0.7))
    for k in range(200):
        ref = (0.3 * math.sin(k * 0.01), 0.0, 0.0)
        a, b = paper.step(0.01 * k, ref, DT), off.step(0.01 * k, ref, DT)
        assert a.u == b.u and b.u_lead == 0.0
        assert a.u == pytest.approx(max(-2.5, min(2.5, a.u_a + a.u_r + a.u_p)), abs=1e-12)


def test_rotor_lead_adds_its_term_and_switches_on_without_a_kick():
    gains = AfcAxisGains(gamma=0.0, eta=0.0, beta=0.5)
    axis = AfcAxis(gains)
    for _ in range(2000):                 # 4 s at a constant error: u_p settles
        before = axis.step(0.0, (0.2, 0.0, 0.0), DT)
    axis.set_gains(replace(gains, rotor_lead=0.5, rotor_lead_filter=0.05))
    after = axis.step(0.0, (0.2, 0.0, 0.0), DT)
    # The lag followed u while the lead was off: the lead (10 x at high frequency) starts
    # from steady state instead of jumping by 9 x u.
    assert abs(after.u - before.u) < 1e-3 * abs(before.u)
    step = axis.step(0.0, (0.25, 0.0, 0.0), DT)
    sum_ = step.u_a + step.u_r + step.u_p
    assert step.u_lead == pytest.approx(9.0 * (sum_ - after.u), rel=1e-3)
    assert step.u == pytest.approx(sum_ + step.u_lead)
    axis.reset()
    assert axis.step(0.0, (0.0, 0.0, 0.0), DT).u == 0.0
