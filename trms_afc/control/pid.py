"""
PID baseline per axis, with a filtered derivative and conditional-integration anti-windup.

It sees exactly what the AFC sees: the quantised angle and the prefiltered reference with its
rate. The derivative is r' minus a low-passed backward difference of the measured angle (so a
reference step gives no derivative kick), the integral stops growing while the output is
saturated in the direction the error asks for. ``windup_share`` < 1 judges that on the
integral term plus that share of the rest (u_p + u_d), as the AFC's ``windup_share`` does
on its adaptive part: 1 is the saturated command itself, 0 the integral alone.
``rotor_lead`` > 0 passes the command through the AFC's lead-lag (1 + rotor_lead p)/(1 +
rotor_lead_filter p) before saturation (``axis.rotor_lead_step``; not a textbook PID, the
same stage the AFC has, so that the baseline may have it too); 0, the default, is no stage.
Built with ``lanes=N`` an axis steps N independent copies on (N,) arrays (``trms_afc.lanes``).
"""

from dataclasses import dataclass
from dataclasses import replace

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
from trms_afc.physics.plant import saturate_one
from trms_afc.physics.plant import U_LIMIT
from trms_afc.physics.sensing import rate_step
from trms_afc.physics.sensing import RateEstimator


@dataclass
class PidAxisGains:
    """Gains of one axis' PID."""

    kp: float = ranged(2.0, 0.0, 500.0, 'proportional gain [V/rad]')
    ki: float = ranged(0.5, 0.0, 500.0, 'integral gain [V/(rad s)]')
    kd: float = ranged(2.0, 0.0, 500.0, 'derivative gain [V s/rad]')
    derivative_cutoff_hz: float = ranged(5.0, 0.1, 500.0, 'cutoff of the derivative filter [Hz]')
    windup_share: float = ranged(1.0, 0.0, 1.0,
                                 'anti-windup: the integral stops while u_i + windup_share * '
                                 '(u_p + u_d) is past the voltage limit in the direction e '
                                 'asks; 1: the whole command, 0: the integral term alone')
    rotor_lead: float = rotor_lead_field('lead of the lead-lag on the command before '
                                         "saturation (the AFC's stage) [s]; 0: none")
    rotor_lead_filter: float = rotor_lead_filter_field(
        'filter time constant of that lead-lag [s]: the command is amplified at most '
        'rotor_lead / rotor_lead_filter times')

    def validate(self, axis: str = 'axis') -> None:
        """Raise ValueError naming the first bad gain."""
        check_gains(self, f'PID gain {axis}',
                    ('kp', 'ki', 'kd', 'windup_share', 'rotor_lead'))
        check(self, f'PID gain {axis}')


@dataclass(slots=True)
class PidAxisTerms:
    """What one axis computed in one step."""

    e: float = 0.0
    de: float = 0.0
    u_p: float = 0.0
    u_i: float = 0.0
    u_d: float = 0.0
    u_lead: float = 0.0     # what the lead-lag added to u_p + u_i + u_d (0 without it)
    u: float = 0.0
    saturated: bool = False


PID_GAIN_COLUMNS = ('kp', 'ki', 'kd', 'windup_share', 'rotor_lead', 'rotor_lead_filter')
TERM_NAMES = tuple(PidAxisTerms.__slots__)
# Rows of an axis' buffer (``ControllerAxis``): the integral, the rate estimator's history
# and time constant, the gains, the terms, the settings, then the lead-lag's filter state.
_P_INTEGRAL = 0
_P_HISTORY = 1
_P_TIME_CONSTANT = _P_HISTORY + 2
_P_GAINS = _P_TIME_CONSTANT + 1
_P_TERMS = _P_GAINS + len(PID_GAIN_COLUMNS)
_P_U_LIMIT = _P_TERMS + len(TERM_NAMES)
_P_ADAPTING = _P_U_LIMIT + 1
_P_REJECTED = _P_ADAPTING + 1
_P_LEAD = _P_REJECTED + 1
PACK_ROWS = _P_LEAD + 1
_P_U = _P_TERMS + TERM_NAMES.index('u')


@kernel
def _pid_lane(angle, r0, r1, dt, integral, history, time_constant, gains, u_limit, adapting,
              terms, j, lagged):
    """
    One PID step of lane ``j`` on screened inputs (``axis.inputs_ok``).

    ``history`` is the rate estimator's (``sensing.rate_step``), ``terms`` (8, N) gets
    ``TERM_NAMES``, ``lagged`` (N,) is the lead-lag's state (``axis.rotor_lead_step``).
    """
    kp = gains[0, j]
    ki = gains[1, j]
    kd = gains[2, j]
    share = gains[3, j]
    e = r0 - angle
    de = r1 - rate_step(history, j, angle, dt, time_constant)
    u_p = kp * e
    u_d = kd * de
    u_i = ki * integral[j]
    u_sum = u_p + u_i + u_d
    u_raw = rotor_lead_step(u_sum, lagged, j, gains[4, j], gains[5, j], dt)
    u = saturate_one(u_raw, u_limit)
    saturated = u != u_raw
    # Conditional integration: no growth that pushes further past the limit, judged on the
    # integral term plus a share of the rest (u_p, u_d and the lead's transients); share 1
    # is the saturated command itself.
    windup = share * u_raw + (1.0 - share) * u_i
    winding = abs(windup) > u_limit and e * windup > 0.0
    if dt > 0.0 and adapting and not winding:
        integral[j] = integral[j] + e * dt
    terms[0, j] = e
    terms[1, j] = de
    terms[2, j] = u_p
    terms[3, j] = ki * integral[j]
    terms[4, j] = u_d
    terms[5, j] = u_raw - u_sum
    terms[6, j] = u
    terms[7, j] = 1.0 if saturated else 0.0


@kernel
def pid_views(pack):
    """
    Return an axis' buffer as ``_pid_lane`` takes it (``ControllerAxis``).

    (integral, rate history, rate time constants, gains, u_limit, adapting, terms, lead
    state): views into ``pack`` and its settings, made once per kernel call.
    """
    return (pack[_P_INTEGRAL], pack[_P_HISTORY:_P_TIME_CONSTANT], pack[_P_TIME_CONSTANT],
            pack[_P_GAINS:_P_TERMS], pack[_P_U_LIMIT, 0], pack[_P_ADAPTING, 0] != 0.0,
            pack[_P_TERMS:_P_U_LIMIT], pack[_P_LEAD])


@kernel
def pid_lanes(angle, r0, r1, r2, dt, pack):
    """Step every lane whose inputs are finite (``_pid_lane``); count the others in ``pack``."""
    integral, history, time_constants, gains, u_limit, adapting, terms, lagged = \
        pid_views(pack)
    for j in range(angle.shape[0]):
        if inputs_ok(angle[j], r0[j], r1[j], r2[j], dt):
            _pid_lane(angle[j], r0[j], r1[j], dt, integral, history, time_constants[j], gains,
                      u_limit, adapting, terms, j, lagged)
        else:
            pack[_P_REJECTED, 0] += 1.0


@kernel
def pid_one(angle, r0, r1, r2, dt, pack):
    """
    As ``pid_lanes`` for one rig with scalar inputs; return the command [V].

    A rejected sample is counted in ``pack`` and the last command held.
    """
    if inputs_ok(angle, r0, r1, r2, dt):
        integral, history, time_constants, gains, u_limit, adapting, terms, lagged = \
            pid_views(pack)
        _pid_lane(angle, r0, r1, dt, integral, history, time_constants[0], gains, u_limit,
                  adapting, terms, 0, lagged)
    else:
        pack[_P_REJECTED, 0] += 1.0
    return pack[_P_U, 0]


@kernel
def pid_pair(pitch, rp0, rp1, rp2, yaw, ry0, ry1, ry2, dt, pack_pitch, pack_yaw):
    """Step both axes of one rig (``pid_one``); return (u_main, u_tail) [V]."""
    return (pid_one(pitch, rp0, rp1, rp2, dt, pack_pitch),
            pid_one(yaw, ry0, ry1, ry2, dt, pack_yaw))


class PidAxis(ControllerAxis):
    """One PID axis: ``step(angle, (r, r', r''), dt)``; the step is the kernel ``_pid_lane``."""

    Gains = PidAxisGains
    Terms = PidAxisTerms
    PACK_ROWS = PACK_ROWS
    GAINS_ROWS = slice(_P_GAINS, _P_TERMS)
    TERMS_ROWS = slice(_P_TERMS, _P_U_LIMIT)
    U_ROW = TERM_NAMES.index('u')
    U_LIMIT_ROW = _P_U_LIMIT
    ADAPTING_ROW = _P_ADAPTING
    REJECTED_ROW = _P_REJECTED
    GAIN_COLUMNS = PID_GAIN_COLUMNS
    # A new cutoff restarts the derivative filter; the integral is kept on a gain change
    # (bumpless only if ki is unchanged).
    ESTIMATOR_GAIN = 'derivative_cutoff_hz'
    one_kernel = staticmethod(pid_one)
    lanes_kernel = staticmethod(pid_lanes)

    def _bind_states(self) -> None:
        self._integral = self._pack[_P_INTEGRAL]
        self._lagged = self._pack[_P_LEAD]

    def _new_estimator(self) -> None:
        pack = self._pack
        self.rate = RateEstimator(self.gains.derivative_cutoff_hz, lanes=self.lanes,
                                  values=pack[_P_HISTORY:_P_TIME_CONSTANT],
                                  time_constants=pack[_P_TIME_CONSTANT])

    @property
    def integral(self):
        """Return the integral of the error [rad s] (a float, or (N,) for lanes)."""
        return float(self._integral[0]) if self.lanes is None else self._integral.copy()

    @integral.setter
    def integral(self, value) -> None:
        self._integral[:] = value

    def reset(self) -> None:
        """Zero the integral, the derivative filter and the lead-lag's state."""
        self._integral[:] = 0.0
        self._lagged[:] = 0.0
        self.rate.reset()

    def estimator(self):
        """Return what estimates this axis' rate (restarted after a gap)."""
        return self.rate


@dataclass
class PidGains:
    """Gains of both axes."""

    pitch: PidAxisGains
    yaw: PidAxisGains


def default_gains() -> PidGains:
    """
    Return the shipped, tuned gains (3 significant digits).

    Round 8 of docs/tuning.md: the best held-out score of the searches whose linearised pitch
    and yaw loops are stable on the paper plant and on 20 plants drawn +/-20 % around it
    (``simulation.linear``); the PIDs of rounds 4 and 5 are linearly unstable near hover
    and limit-cycle in calm air. Its anti-windup shares were chosen the way the AFC's were
    (docs/tuning.md, Anti-windup): pitch 0.5, yaw 1 scored 0.1186 rad held out against
    0.1241 with 1 on both axes. Round 12 gave it the AFC's rotor lead, as the AFC's round 10
    started it (pitch 0.3 s, yaw 0.25 s, filter 0.1 s): 0.1028 held out, better than the
    three searches from there (0.1043-0.1110). Round 13 tried the shares again with the
    lead: pitch 0.4 (yaw 1) scores 0.1020, the best, and ships.
    """
    return PidGains(
        pitch=PidAxisGains(kp=1.4, ki=55.5, kd=15.5, derivative_cutoff_hz=9.62,
                           windup_share=0.4, rotor_lead=0.3, rotor_lead_filter=0.1),
        yaw=PidAxisGains(kp=10.5, ki=24.6, kd=11.9, derivative_cutoff_hz=1.69,
                         windup_share=1.0, rotor_lead=0.25, rotor_lead_filter=0.1))


def without_lead(gains: PidGains) -> PidGains:
    """Return ``gains`` with both axes' lead-lag off (``rotor_lead`` 0): a plain PID."""
    return PidGains(pitch=replace(gains.pitch, rotor_lead=0.0),
                    yaw=replace(gains.yaw, rotor_lead=0.0))


class PidTwoAxisController(TwoAxisController):
    """Both axes' PID: ``step(pitch, yaw, ref_pitch, ref_yaw, dt)`` -> volts."""

    kind = 'pid'
    pair_kernel = staticmethod(pid_pair)

    def __init__(self, gains: PidGains = None, u_limit: float = U_LIMIT, lanes: int = None):
        gains = gains or default_gains()
        super().__init__(PidAxis(gains.pitch, u_limit, lanes), PidAxis(gains.yaw, u_limit, lanes))
