"""
Robust adaptive fuzzy controller (AFC), eqs (35)-(55) of Zeghlache et al. (2020).

Per axis (no decoupling between the axes, as in the paper)::

    s      = e'' + 2*lambda*e' + lambda^2*e                  (19), (20)
    xi     = normalised product of Gaussian memberships on (e, e'); 5 x 5 = 25 rules (33)
    u_a    = Theta^T xi                                      (46), (47)
    Theta' = gamma*s*xi - sigma*Theta,   Theta(0) = 0        (48), (49)
    u_r    = eps_hat*tanh(s/chi)                             (50), (51)
    eps'   = eta*s*tanh(s/chi) - sigma_eps*eps_hat, eps(0)=0 (52), (53)
    u_p    = beta*s                                          (54), (55)
    u      = u_a + u_r + u_p                                 (44), (45)

The numerator of (33) as printed is identically 1 and (34)/(39) swap W and Theta; we use the
normalised basis and call the adapted vector Theta (model-notes.md). With sigma-modification
the closed loop is uniformly ultimately bounded (81): errors converge to a ball, not to zero.

e'' is never obtained by differentiating angles twice: e'' = r'' - y''_hat, with r'' from the
reference prefilter and y''_hat from an ``AccelerationObserver`` on the measured angle; e' uses
its rate estimate likewise.

Large errors (not in the paper): e enters s bounded by ``e_max``, so after an overload the
beam is brought back at a bounded rate rather than by saturated bang-bang.

Rotor lead (not in the paper): the command reaches the thrust through the rotor's first-order
lag (6), T11/T10 = 1.2 s main, T21/T20 = 1.0 s tail, which (44) ignores. A lead-lag
(1 + rotor_lead*p)/(1 + rotor_lead_filter*p) on u_a + u_r + u_p, before saturation, cancels
part of it (``rotor_lead_step``); rotor_lead = 0 is the paper's controller.

Anti-windup (not in the paper): when the command saturates and s asks for more in the same
direction, the gradient terms gamma*s*xi and eta*s*tanh(s/chi) are frozen (leakage goes on);
and Theta, eps_hat are projected onto |Theta| <= theta_max, 0 <= eps_hat <= eps_max.
``windup_share`` < 1 judges the saturation on u_a + u_r plus that share of the rest of the
command only, so that u_p and the rotor lead's transients stop the learning less often
(docs/tuning.md, "Anti-windup").
"""

from dataclasses import dataclass
import math

import numpy as np

from trms_afc.base.fields import check
from trms_afc.base.fields import ranged
from trms_afc.base.jit import kernel
from trms_afc.control.axis import check_gains
from trms_afc.control.axis import ControllerAxis
from trms_afc.control.axis import inputs_ok
from trms_afc.control.axis import rotor_lead_field
from trms_afc.control.axis import rotor_lead_filter_field
from trms_afc.control.axis import rotor_lead_step
from trms_afc.control.axis import TwoAxisController
from trms_afc.control.observer import AccelerationObserver
from trms_afc.control.observer import observe
from trms_afc.physics.plant import saturate_one
from trms_afc.physics.plant import U_LIMIT

# Centres of NB, NS, ZE, PS, PB on a normalised universe [-1, 1] (Fig. 2).
SET_CENTRES = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
SET_WIDTH = 0.25          # Gaussian sigma on the normalised universe: neighbours cross at 0.61


_CENTRES_OVER_WIDTH = SET_CENTRES / SET_WIDTH
_N_RULES = SET_CENTRES.size ** 2


def fuzzy_basis(e: float, de: float, e_scale: float, de_scale: float) -> np.ndarray:
    """
    Return the normalised fuzzy basis xi (25,): product inference on (e, e'), eq (33) corrected.

    Inputs are clamped to their universe, where the outermost sets keep full membership, so
    the normalisation never divides by zero. With product inference over a full grid of rules
    the normaliser factorises, sum_jk mu_j*nu_k = (sum_j mu_j)*(sum_k nu_k), so xi is the
    outer product of the two normalised membership vectors (``_memberships``, as the
    kernel computes them); rule j*5 + k.
    """
    mu = np.array(_memberships(float(e), float(e_scale)))
    nu = np.array(_memberships(float(de), float(de_scale)))
    return np.outer(mu, nu).ravel()


# Gains that may be switched off (0) to study the controller term by term.
NON_NEGATIVE = ('gamma', 'sigma', 'eta', 'sigma_eps', 'beta', 'rotor_lead', 'windup_share')


@dataclass
class AfcAxisGains:
    """Gains of one axis' AFC; all are ROS parameters too."""

    lam: float = ranged(2.0, 0.05, 20.0, "lambda of s = e'' + 2 lambda e' + lambda^2 e (19) [1/s]")
    gamma: float = ranged(5.0, 0.0, 1000.0,
                          'adaptation rate of Theta (48); 0 freezes the fuzzy part')
    sigma: float = ranged(0.01, 0.0, 10.0, 'sigma-modification leakage of Theta (48) [1/s]')
    eta: float = ranged(0.5, 0.0, 1000.0, 'adaptation rate of eps_hat (52)')
    sigma_eps: float = ranged(0.05, 0.0, 10.0, 'leakage of eps_hat (52) [1/s]')
    chi: float = ranged(0.2, 0.001, 10.0, 'boundary-layer width of tanh(s/chi) in u_r (50)')
    beta: float = ranged(0.5, 0.0, 100.0, 'proportional gain on s, u_p = beta s (54) [V]')
    e_scale: float = ranged(0.5, 0.001, 3.0, 'universe of discourse of e, centre of PB [rad]')
    de_scale: float = ranged(1.0, 0.001, 20.0, "universe of discourse of e' [rad/s]")
    theta_max: float = ranged(20.0, 0.001, 200.0, 'projection bound on |Theta| [V]')
    eps_max: float = ranged(2.5, 0.001, 50.0, 'projection bound on eps_hat [V]')
    observer_bandwidth: float = ranged(20.0, 0.5, 500.0,
                                       'poles of the acceleration observer [rad/s]')
    e_max: float = ranged(10.0, 0.01, 10.0,
                          'bound on e in s (not in the paper): a large error asks for a '
                          'bounded approach rate [rad]')
    rotor_lead: float = rotor_lead_field('lead time of the lead-lag on the command that '
                                         'offsets part of the rotor lag (not in the '
                                         'paper); 0 switches it off [s]')
    rotor_lead_filter: float = rotor_lead_filter_field(
        'time constant of the pole of that lead-lag: the command is amplified at most '
        'rotor_lead / rotor_lead_filter times [s]')
    windup_share: float = ranged(1.0, 0.0, 1.0,
                                 'anti-windup: the adaptation stops while u_a + u_r + '
                                 'windup_share * (the rest of the command) is past the '
                                 'voltage limit in the direction s asks; 1: the whole '
                                 'command, 0: the adaptive part alone')

    def validate(self, axis: str = 'axis') -> None:
        """Raise ValueError naming the first non-positive or non-finite gain."""
        check_gains(self, f'AFC gain {axis}', NON_NEGATIVE)
        check(self, f'AFC gain {axis}')


@dataclass(slots=True)
class AxisTerms:
    """What one axis computed in one step (for tuning topics and logs; arrays in lanes mode)."""

    s: float = 0.0
    e: float = 0.0
    de: float = 0.0
    dde: float = 0.0
    u_a: float = 0.0
    u_r: float = 0.0
    u_p: float = 0.0
    u: float = 0.0
    eps_hat: float = 0.0
    theta_norm: float = 0.0
    u_lead: float = 0.0
    saturated: bool = False


AFC_GAIN_COLUMNS = ('lam', 'gamma', 'sigma', 'eta', 'sigma_eps', 'chi', 'beta', 'e_scale',
                    'de_scale', 'theta_max', 'eps_max', 'observer_bandwidth', 'e_max',
                    'rotor_lead', 'rotor_lead_filter', 'windup_share')
(_LAM, _GAMMA, _SIGMA, _ETA, _SIGMA_EPS, _CHI, _BETA, _E_SCALE, _DE_SCALE, _THETA_MAX,
 _EPS_MAX, _OBSERVER, _E_MAX, _LEAD, _LEAD_FILTER,
 _WINDUP_SHARE) = range(len(AFC_GAIN_COLUMNS))
TERM_NAMES = tuple(AxisTerms.__slots__)
# Rows of an axis' buffer (``ControllerAxis``): Theta, eps_hat, the observer's values and
# started flag, the gains, the terms, the settings, then the rotor lead's filter state.
_P_THETA = 0
_P_EPS = _P_THETA + _N_RULES
_P_OBSERVED = _P_EPS + 1
_P_STARTED = _P_OBSERVED + 3
_P_GAINS = _P_STARTED + 1
_P_TERMS = _P_GAINS + len(AFC_GAIN_COLUMNS)
_P_U_LIMIT = _P_TERMS + len(TERM_NAMES)
_P_ADAPTING = _P_U_LIMIT + 1
_P_MAX_STEP = _P_ADAPTING + 1
_P_REJECTED = _P_MAX_STEP + 1
_P_LEAD = _P_REJECTED + 1
PACK_ROWS = _P_LEAD + 1
_P_U = _P_TERMS + TERM_NAMES.index('u')


@kernel
def _gauss(d):
    """Return exp(-d^2 / 2): a Gaussian membership at ``d`` set widths from its centre."""
    return math.exp(-0.5 * d * d)


@kernel
def _memberships(x, scale):
    """
    Return the 5 normalised memberships of ``x`` clamped to +/-``scale`` (NB .. PB).

    A tuple, not an array: the control step makes no heap allocation.
    """
    z = min(max(x, -scale), scale) / (scale * SET_WIDTH)
    m0 = _gauss(z - _CENTRES_OVER_WIDTH[0])
    m1 = _gauss(z - _CENTRES_OVER_WIDTH[1])
    m2 = _gauss(z - _CENTRES_OVER_WIDTH[2])
    m3 = _gauss(z - _CENTRES_OVER_WIDTH[3])
    m4 = _gauss(z - _CENTRES_OVER_WIDTH[4])
    total = m0 + m1 + m2 + m3 + m4
    return (m0 / total, m1 / total, m2 / total, m3 / total, m4 / total)


@kernel
def _afc_lane(angle, r0, r1, r2, dt, theta, eps_hat, observed, started, gains, u_limit,
              adapting, max_step, terms, j, lagged):
    """
    One AFC step (35)-(55) of lane ``j`` on screened inputs; ``terms`` (12, N) gets TERM_NAMES.

    ``theta`` (25, N), ``eps_hat`` (N,), ``observed``/``started`` the lane's acceleration
    observer (``observer.observe``), ``gains`` the (15, N) table of AFC_GAIN_COLUMNS,
    ``lagged`` (N,) the rotor lead's state (``rotor_lead_step``).
    """
    lam = gains[_LAM, j]
    observe(observed, started, j, angle, dt, gains[_OBSERVER, j], max_step)
    e = r0 - angle
    de = r1 - observed[1, j]
    dde = r2 - observed[2, j]
    # (19) with e bounded: past e_max, s = 0 asks for a steady approach at lam*e_max/2
    # instead of an acceleration the motors cannot give (the wound-up bang-bang of an
    # overload); inside it, s is the paper's.
    e_max = gains[_E_MAX, j]
    s = dde + 2.0 * lam * de + lam * lam * min(max(e, -e_max), e_max)
    mu = _memberships(e, gains[_E_SCALE, j])
    nu = _memberships(de, gains[_DE_SCALE, j])
    th = math.tanh(s / gains[_CHI, j])
    u_a = 0.0
    for a in range(5):                  # xi = mu (outer) nu, rule a*5 + b (33), corrected
        for b in range(5):
            u_a += theta[a * 5 + b, j] * (mu[a] * nu[b])
    u_r = eps_hat[j] * th
    u_p = gains[_BETA, j] * s
    u_sum = u_a + u_r + u_p
    u_raw = rotor_lead_step(u_sum, lagged, j, gains[_LEAD, j], gains[_LEAD_FILTER, j], dt)
    u = saturate_one(u_raw, u_limit)
    saturated = u != u_raw
    # Conditional adaptation: no learning that pushes further past the limit, judged on the
    # adaptive part plus a share of the rest (u_p and the lead's transients); share 1 is
    # the saturated command itself.
    share = gains[_WINDUP_SHARE, j]
    windup = share * u_raw + (1.0 - share) * (u_a + u_r)
    winding = abs(windup) > u_limit and s * windup > 0.0
    if dt > 0.0 and adapting:
        grow = 0.0 if winding else 1.0
        # Forward Euler of (48): theta + dt*(gamma*s*xi - sigma*theta).
        leak = 1.0 - dt * gains[_SIGMA, j]
        push = (dt * gains[_GAMMA, j] * s) * grow
        for a in range(5):
            for b in range(5):
                k = a * 5 + b
                theta[k, j] = theta[k, j] * leak
                if grow != 0.0:
                    theta[k, j] = theta[k, j] + push * (mu[a] * nu[b])
        eps = eps_hat[j] + dt * (grow * gains[_ETA, j] * s * th
                                 - gains[_SIGMA_EPS, j] * eps_hat[j])
        eps_hat[j] = min(max(eps, 0.0), gains[_EPS_MAX, j])
    squares = 0.0
    for k in range(25):
        squares += theta[k, j] * theta[k, j]
    norm = math.sqrt(squares)
    theta_max = gains[_THETA_MAX, j]
    if norm > theta_max:
        shrink = theta_max / norm
        for k in range(25):
            theta[k, j] = theta[k, j] * shrink
        norm = theta_max
    terms[0, j] = s
    terms[1, j] = e
    terms[2, j] = de
    terms[3, j] = dde
    terms[4, j] = u_a
    terms[5, j] = u_r
    terms[6, j] = u_p
    terms[7, j] = u
    terms[8, j] = eps_hat[j]
    terms[9, j] = norm
    terms[10, j] = u_raw - u_sum
    terms[11, j] = 1.0 if saturated else 0.0


@kernel
def afc_views(pack):
    """
    Return an axis' buffer as ``_afc_lane`` takes it (``ControllerAxis``).

    (Theta, eps_hat, observer values, observer started, gains, u_limit, adapting, max_step,
    terms, rotor lead state): views into ``pack`` and its settings, made once per kernel
    call.
    """
    return (pack[_P_THETA:_P_EPS], pack[_P_EPS], pack[_P_OBSERVED:_P_STARTED],
            pack[_P_STARTED], pack[_P_GAINS:_P_TERMS], pack[_P_U_LIMIT, 0],
            pack[_P_ADAPTING, 0] != 0.0, pack[_P_MAX_STEP, 0], pack[_P_TERMS:_P_U_LIMIT],
            pack[_P_LEAD])


@kernel
def afc_lanes(angle, r0, r1, r2, dt, pack):
    """Step every lane whose inputs are finite (``_afc_lane``); count the others in ``pack``."""
    theta, eps_hat, observed, started, gains, u_limit, adapting, max_step, terms, lagged = \
        afc_views(pack)
    for j in range(angle.shape[0]):
        if inputs_ok(angle[j], r0[j], r1[j], r2[j], dt):
            _afc_lane(angle[j], r0[j], r1[j], r2[j], dt, theta, eps_hat, observed, started,
                      gains, u_limit, adapting, max_step, terms, j, lagged)
        else:
            pack[_P_REJECTED, 0] += 1.0


@kernel
def afc_one(angle, r0, r1, r2, dt, pack):
    """
    As ``afc_lanes`` for one rig with scalar inputs; return the command [V].

    A rejected sample is counted in ``pack`` and the last command held.
    """
    if inputs_ok(angle, r0, r1, r2, dt):
        theta, eps_hat, observed, started, gains, u_limit, adapting, max_step, terms, \
            lagged = afc_views(pack)
        _afc_lane(angle, r0, r1, r2, dt, theta, eps_hat, observed, started, gains, u_limit,
                  adapting, max_step, terms, 0, lagged)
    else:
        pack[_P_REJECTED, 0] += 1.0
    return pack[_P_U, 0]


@kernel
def afc_pair(pitch, rp0, rp1, rp2, yaw, ry0, ry1, ry2, dt, pack_pitch, pack_yaw):
    """Step both axes of one rig (``afc_one``); return (u_main, u_tail) [V]."""
    return (afc_one(pitch, rp0, rp1, rp2, dt, pack_pitch),
            afc_one(yaw, ry0, ry1, ry2, dt, pack_yaw))


class AfcAxis(ControllerAxis):
    """
    The AFC of one axis (35)-(55), stepped with the measured dt (the kernel ``_afc_lane``).

    With ``lanes=N`` it runs N independent copies at once (angles and references of shape
    (N,), Theta of shape (25, N): lanes last, eps_hat of shape (N,)), same gains, same code.
    """

    Gains = AfcAxisGains
    Terms = AxisTerms
    PACK_ROWS = PACK_ROWS
    GAINS_ROWS = slice(_P_GAINS, _P_TERMS)
    TERMS_ROWS = slice(_P_TERMS, _P_U_LIMIT)
    U_ROW = TERM_NAMES.index('u')
    U_LIMIT_ROW = _P_U_LIMIT
    ADAPTING_ROW = _P_ADAPTING
    REJECTED_ROW = _P_REJECTED
    GAIN_COLUMNS = AFC_GAIN_COLUMNS
    ESTIMATOR_GAIN = 'observer_bandwidth'
    one_kernel = staticmethod(afc_one)        # (35)-(55) for one rig
    lanes_kernel = staticmethod(afc_lanes)

    def _bind_states(self) -> None:
        self._theta = self._pack[_P_THETA:_P_EPS]
        self._eps_hat = self._pack[_P_EPS]
        self._lagged = self._pack[_P_LEAD]

    def _new_estimator(self) -> None:
        pack = self._pack
        self.observer = AccelerationObserver(self.gains.observer_bandwidth, lanes=self.lanes,
                                             values=pack[_P_OBSERVED:_P_STARTED],
                                             started=pack[_P_STARTED])
        pack[_P_MAX_STEP] = self.observer.max_step

    @property
    def theta(self) -> np.ndarray:
        """Return Theta: (25,) for one rig, (25, N) for lanes (a view: writable in place)."""
        return self._theta[:, 0] if self.lanes is None else self._theta

    @property
    def eps_hat(self):
        """Return the robust term's adapted bound [V] (a float, or (N,) for lanes)."""
        return float(self._eps_hat[0]) if self.lanes is None else self._eps_hat.copy()

    @eps_hat.setter
    def eps_hat(self, value) -> None:
        self._eps_hat[:] = value

    def reset(self) -> None:
        """Zero Theta, eps_hat and the rotor lead, as at t = 0; restart the observer."""
        self._theta[:] = 0.0
        self._eps_hat[:] = 0.0
        self._lagged[:] = 0.0
        self.observer.reset()

    def estimator(self):
        """Return what estimates this axis' rate and acceleration (restarted after a gap)."""
        return self.observer


@dataclass
class AfcGains:
    """Gains of both axes."""

    pitch: AfcAxisGains
    yaw: AfcAxisGains


def default_gains() -> AfcGains:
    """
    Return the shipped, tuned gains (3 significant digits).

    Round 10 of docs/tuning.md: the round 4 gains with the rotor lead, searched again; of
    its three seeds, the one with the AFC's best held-out score. Pitch's anti-windup judges
    the adaptive part alone (``windup_share`` 0), yaw's the whole command: held out within
    0.0001 rad of the best share tried, without its loss to a faster step shaping
    (docs/tuning.md, "Anti-windup").
    """
    return AfcGains(
        pitch=AfcAxisGains(lam=3.45, gamma=8.53, sigma=0.00523, eta=0.224, sigma_eps=0.012,
                           chi=2.78, beta=0.831, e_scale=0.387, de_scale=2.7,
                           observer_bandwidth=20.6, e_max=0.464, rotor_lead=0.325,
                           rotor_lead_filter=0.0475, windup_share=0.0),
        yaw=AfcAxisGains(lam=2.86, gamma=24.4, sigma=0.00449, eta=0.153, sigma_eps=0.146,
                         chi=0.742, beta=0.123, e_scale=0.0806, de_scale=2.83,
                         observer_bandwidth=36.1, e_max=2.43, rotor_lead=0.38,
                         rotor_lead_filter=0.141))


class AfcTwoAxisController(TwoAxisController):
    """Both axes' AFC: ``step(pitch, yaw, ref_pitch, ref_yaw, dt)`` -> volts."""

    kind = 'afc'
    pair_kernel = staticmethod(afc_pair)

    def __init__(self, gains: AfcGains = None, u_limit: float = U_LIMIT, lanes: int = None):
        gains = gains or default_gains()
        super().__init__(AfcAxis(gains.pitch, u_limit, lanes), AfcAxis(gains.yaw, u_limit, lanes))
