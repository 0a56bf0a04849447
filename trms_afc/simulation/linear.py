"""
Linear analysis of the pitch loop: how much damping a PID can give the TRMS beam.

The pitch axis of eqs (1) and (6), linearised at rest at a pitch operating point psi0 held by
its hover voltage (no wind, the yaw axis at rest, so the gyroscopic and centrifugal terms of
(1), products with the yaw rate, drop out)::

    I1 psi'' = dM1/dtau1 tau1 - Mg cos(psi0) psi - B1psi psi'     dM1/dtau1 = 2 a1 |tau0| + b1
    T11 tau1' = k1 u - T10 tau1                                  tau0 = k1 u0 / T10

The controller is the kernel's PID (``control.pid``): u = kp e + ki int(e) + kd (r' - v),
v the rate estimate, a first-order low pass (the derivative cutoff) of the angle's rate;
optionally with an acceleration term -kdd a (a the same low pass of psi''), the e'' that
the AFC's s has and a PID has not; and the lead-lag (1 + rotor_lead p)/(1 +
rotor_lead_filter p) on u if the gains have one (``axis.rotor_lead_step``). The sample, the
hold and the command delay, (command_delay + 1/2) control periods, enter as a first-order
Pade approximation. With r = 0 the closed loop
is linear: its least damping ratio over the operating points says how oscillatory a
controller of these gains is near hover, whatever excites it (the turbulence does). The yaw
loop is linearised the same way (``axis_model``), with the pitch held.
"""

from dataclasses import dataclass
from dataclasses import replace
import math
from typing import Dict
from typing import Sequence
from typing import Tuple

import numpy as np

from trms_afc.control.afc import AfcGains
from trms_afc.control.pid import PidAxisGains
from trms_afc.control.pid import PidGains
from trms_afc.control.reference import ReferenceSpec
from trms_afc.physics import plant_file
from trms_afc.physics.plant import hover_voltage
from trms_afc.physics.plant import make_params
from trms_afc.physics.plant import PlantParams
from trms_afc.physics.plant import PRESETS
from trms_afc.physics.plant import rotor_for_thrust
from trms_afc.physics.plant import rotor_thrust
from trms_afc.physics.wind import Jerk
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.monte_carlo import DEFAULT_SPREAD
from trms_afc.simulation.monte_carlo import draw_variants

OPERATING_POINTS = (0.0, 0.2, 0.4)   # [rad] pitch, inside the Test 1-4 references
# States of the closed loop: pitch, its rate, tau1, the integral of e, the rate and
# acceleration estimates, the Pade state of the delay, the lead-lag's lag of u.
N_STATES = 8


@dataclass(frozen=True)
class LoopDelay:
    """What delays a command on the rig: the sample and hold and the command delay."""

    control_period: float = 2e-3    # [s]
    command_delay: int = 1          # control periods

    @property
    def seconds(self) -> float:
        """Return the total delay [s]: the hold's half period plus the queued periods."""
        return self.control_period * (self.command_delay + 0.5)


AXES = ('pitch', 'yaw')


def axis_model(axis: str, psi0: float, p: PlantParams) -> Tuple[float, ...]:
    """
    Return one axis linearised at rest, the beam held at pitch ``psi0`` by its hover voltage.

    (inertia, viscous friction, stiffness, dM/dtau, k, T0, T1) of
    ``inertia angle'' = dM/dtau tau - viscous angle' - stiffness angle`` and
    ``T1 tau' = k u - T0 tau``. Pitch: eqs (1), (6), the stiffness of gravity. Yaw: eqs (4),
    (7) (Kcable is the stiffness), its rotor at the speed whose thrust holds the steady
    cross reaction kc m of the hovering main rotor, eq (10).
    """
    tau1 = p.k1 * hover_voltage(psi0, p) / p.T10
    if axis == 'pitch':
        return (p.I1, p.B1psi, p.Mg * math.cos(psi0), 2.0 * p.a1 * abs(tau1) + p.b1, p.k1,
                p.T10, p.T11)
    if axis != 'yaw':
        raise ValueError(f'axis must be one of {AXES}, got {axis!r}')
    m_cross = (tau1 * p.T10 / (p.k1 * p.u_limit) if p.cross_from_tau
               else rotor_thrust(tau1, p.a1, p.b1))
    tau2 = rotor_for_thrust(p.kc * m_cross, p.a2, p.b2)
    return (p.I2, p.B1phi, p.Kcable, 2.0 * p.a2 * abs(tau2) + p.b2, p.k2, p.T20, p.T21)


def closed_loop_matrix(gains: PidAxisGains, psi0: float, p: PlantParams,
                       delay: LoopDelay = LoopDelay(), kdd: float = 0.0,
                       axis: str = 'pitch') -> np.ndarray:
    """Return A (8 x 8) of x' = A x: ``axis`` under ``gains``, linearised at pitch ``psi0``."""
    inertia, viscous, stiffness, dm, k, t0, t1 = axis_model(axis, psi0, p)
    tf = 1.0 / (2.0 * math.pi * gains.derivative_cutoff_hz)
    d = delay.seconds
    ratio = gains.rotor_lead / gains.rotor_lead_filter

    def rhs(x):
        angle, rate, tau, integral, v, a, w, lag = x
        acc = (dm * tau - stiffness * angle - viscous * rate) / inertia
        u = -gains.kp * angle + gains.ki * integral - gains.kd * v - kdd * a
        # The lead-lag as the kernel writes it: ratio u + (1 - ratio) lag (without: u)
        out = ratio * u + (1.0 - ratio) * lag if gains.rotor_lead else u
        # Pade (1 - s d/2) / (1 + s d/2) = -1 + 2 / (1 + s d/2)
        applied = -out + 2.0 * w
        return np.array([rate, acc, (k * applied - t0 * tau) / t1, -angle,
                         (rate - v) / tf, (acc - a) / tf, 2.0 * (out - w) / d,
                         (u - lag) / gains.rotor_lead_filter])

    return np.column_stack([rhs(column) for column in np.eye(N_STATES)])


def least_damped(a: np.ndarray, delay: LoopDelay) -> Tuple[float, float]:
    """
    Return (damping ratio, frequency [Hz]) of the least damped eigenvalue of ``a``.

    Only modes below the control rate's Nyquist frequency count: faster ones are artefacts of
    the continuous model (an unstable one still counts, as a ratio < 0).
    """
    nyquist = math.pi / delay.control_period
    worst = (math.inf, 0.0)
    for value in np.linalg.eigvals(a):
        size = abs(value)
        if size == 0.0 or (size > nyquist and value.real < 0.0):
            continue
        zeta = -value.real / size
        if zeta < worst[0]:
            worst = (float(zeta), float(abs(value.imag)) / (2.0 * math.pi))
    return worst


def damping(gains: PidAxisGains, p: PlantParams, delay: LoopDelay = LoopDelay(),
            kdd: float = 0.0, points: Sequence[float] = OPERATING_POINTS,
            axis: str = 'pitch') -> Dict[str, float]:
    """Return the least damping ratio over ``points`` and where: zeta, frequency_hz, pitch."""
    out = {'zeta': math.inf, 'frequency_hz': 0.0, 'pitch': 0.0}
    for psi0 in points:
        zeta, freq = least_damped(closed_loop_matrix(gains, psi0, p, delay, kdd, axis),
                                  delay)
        if zeta < out['zeta']:
            out = {'zeta': zeta, 'frequency_hz': freq, 'pitch': float(psi0)}
    return out


def most_damped(box: Dict[str, Tuple[float, float]], p: PlantParams,
                delay: LoopDelay = LoopDelay(), seed: int = 0, maxiter: int = 200,
                points: Sequence[float] = OPERATING_POINTS) -> Tuple[Dict[str, float], float]:
    """
    Search ``box`` ({gain: (low, high)}, log scale) for the gains of the most damped loop.

    The gains are those of ``PidAxisGains`` plus, if the box has it, ``kdd``. Returns
    ({gain: value}, least damping ratio over ``points``), by scipy's differential evolution
    with ``seed`` (deterministic).
    """
    from scipy.optimize import differential_evolution
    names = list(box)
    bounds = [(math.log(lo), math.log(hi)) for lo, hi in box.values()]

    def gains_of(x):
        values = dict(zip(names, np.exp(x)))
        kdd = values.pop('kdd', 0.0)
        return PidAxisGains(**values), kdd

    def cost(x):
        gains, kdd = gains_of(x)
        return -damping(gains, p, delay, kdd, points)['zeta']

    result = differential_evolution(cost, bounds, seed=seed, maxiter=maxiter, tol=1e-8,
                                    polish=False)
    return dict(zip(names, (float(v) for v in np.exp(result.x)))), float(-result.fun)


# The plants of Test 4's Monte Carlo: its 100 variants, seed 21, +/-20 %.
DRAWS = 100
DRAW_SEED = 21


def drawn_plants(params: PlantParams, n: int, seed: int,
                 spread: float = DEFAULT_SPREAD) -> list:
    """Return the ``n`` plants that ``draw_variants(n, spread, seed)`` makes of ``params``."""
    return [make_params('paper', scale, base=params)
            for scale in draw_variants(n, spread, seed).scales]


def damping_over_draws(gains: PidAxisGains, params: PlantParams = PRESETS['paper'],
                       n: int = DRAWS, seed: int = DRAW_SEED, spread: float = DEFAULT_SPREAD,
                       axis: str = 'pitch') -> Dict[str, float]:
    """
    Return the least damping of the ``axis`` loop over the Monte Carlo's plant draws.

    The draws are ``drawn_plants(params, n, seed, spread)``: for the paper preset and the
    default seed, the plants the paper suite flies in Test 4's Monte Carlo. Returns
    {'min', 'median', 'unstable' (how many draws < 0), 'draws'}.
    """
    zetas = np.array([damping(gains, plant, axis=axis)['zeta']
                      for plant in drawn_plants(params, n, seed, spread)])
    return {'min': float(np.min(zetas)), 'median': float(np.median(zetas)),
            'unstable': int(np.count_nonzero(zetas < 0.0)), 'draws': int(n)}


CALM_PITCH = 0.4          # [rad] the calm-air hold of ``calm_swing``
CALM_DURATION = 40.0      # [s]
ACCELERATION_BOX = (0.01, 200.0)   # [V s^2/rad] of kdd in ``damping_report``


def calm_swing(gains, plant_path: str = '', pitch: float = CALM_PITCH,
               duration: float = CALM_DURATION) -> Dict[str, float]:
    """
    Fly ``gains`` (``PidGains`` or ``AfcGains``) in calm air, holding ``pitch``, kicked at 10 s.

    Returns the pitch error's swing (largest distance from its mean) over the last quarter
    of the run [rad], ``decay`` (that swing over the one of the quarter before: about 1 for a
    limit cycle, well under 1 for a loop that settles) and the peak frequency [Hz] of the
    error over the last half. Ideal sensing: nothing but the loop itself excites it.
    """
    kind = 'afc' if isinstance(gains, AfcGains) else 'pid'
    sc = Scenario(name='calm_hold', duration=duration, plant_file=plant_path,
                  reference_yaw=ReferenceSpec('constant'),
                  reference_pitch=ReferenceSpec('constant', 0.0, 20.0, pitch, 0.0),
                  jerks=[Jerk(10.0, 0.02, 0.0, 0.2)], **{f'{kind}_gains': gains})
    series = simulate(sc, kind, ideal_sensing=True).series
    t, e = series['t'], series['raw_pitch'] - series['pitch']

    def swing(a, b):
        part = e[(t >= a * duration) & (t < b * duration)]
        return float(np.max(np.abs(part - np.mean(part))))

    late = e[t >= 0.5 * duration]
    spectrum = np.abs(np.fft.rfft(late - np.mean(late)))
    peak = np.fft.rfftfreq(late.size, float(t[1] - t[0]))[int(np.argmax(spectrum[1:])) + 1]
    return {'swing_rad': swing(0.75, 1.0), 'decay': swing(0.75, 1.0) / swing(0.5, 0.75),
            'peak_hz': float(peak)}


def damping_report(shipped: PidGains, box: Dict[str, Tuple[float, float]],
                   plant_path: str = '', seed: int = 0, maxiter: int = 200,
                   afc_gains: AfcGains = None) -> dict:
    """
    How damped can a PID make the pitch loop: the shipped PID, the most damped in ``box``.

    Also the most damped loop with an acceleration term (``kdd``, the e'' of the AFC's s)
    over the same box and budget, and both PIDs flown in calm air (``calm_swing``); with
    ``afc_gains``, that AFC flown the same way.
    """
    p = plant_file.read(plant_path) if plant_path else PRESETS['paper']
    best, _ = most_damped(box, p, seed=seed, maxiter=maxiter)
    best_dd, _ = most_damped(dict(box, kdd=ACCELERATION_BOX), p, seed=seed, maxiter=maxiter)
    # The gains outside the box (windup_share, the lead-lag) stay the shipped pitch's.
    damped = replace(shipped, pitch=replace(shipped.pitch, **best))
    rows = {'shipped': dict(gains=dict(shipped.pitch.__dict__),
                            **damping(shipped.pitch, p),
                            calm=calm_swing(shipped, plant_path),
                            over_draws=damping_over_draws(shipped.pitch, p)),
            'most_damped_pid': dict(gains=dict(damped.pitch.__dict__), **damping(damped.pitch, p),
                                    calm=calm_swing(damped, plant_path),
                                    over_draws=damping_over_draws(damped.pitch, p)),
            'most_damped_with_acceleration': dict(
                gains=best_dd, **damping(replace(shipped.pitch, **{k: v for k, v in best_dd.items()
                                                                   if k != 'kdd'}), p,
                                         kdd=best_dd['kdd']))}
    return {'plant': plant_path or 'paper', 'operating_points': list(OPERATING_POINTS),
            'delay_s': LoopDelay().seconds, 'rows': rows,
            'shipped_yaw': dict(damping(shipped.yaw, p, axis='yaw'),
                                over_draws=damping_over_draws(shipped.yaw, p, axis='yaw')),
            'afc_calm': calm_swing(afc_gains, plant_path) if afc_gains else None}


def damping_markdown(report: dict) -> str:
    """Render ``damping_report`` as a Markdown table."""
    points = ', '.join(f'{v:g}' for v in report['operating_points'])
    lines = [f'Pitch loop linearised at {points} rad ({report["plant"]} plant, '
             f'{report["delay_s"] * 1e3:g} ms delay): least damping ratio and its mode; '
             f'the same over the plants of the Monte Carlo of Test 4 ({DRAWS} draws, seed '
             f'{DRAW_SEED}); calm air at {CALM_PITCH:g} rad: swing of the error over the last '
             '10 s and its decay (about 1: a limit cycle).', '',
             '| controller | kp | ki | kd | cutoff [Hz] | kdd | least damping | at [Hz] / '
             f'[rad] | over {DRAWS} plant draws: min / median / unstable | calm swing [rad] | '
             'decay |', '|---|---|---|---|---|---|---|---|---|---|---|']
    for name, row in report['rows'].items():
        g = row['gains']
        calm = row.get('calm')
        calm_cells = (f'{calm["swing_rad"]:.4f} | {calm["decay"]:.2f}' if calm
                      else 'not flown (no such kernel) | -')
        draws = row.get('over_draws')
        if draws:
            calm_cells = (f'{draws["min"]:.3f} / {draws["median"]:.3f} / {draws["unstable"]} | '
                          + calm_cells)
        else:
            calm_cells = '- | ' + calm_cells
        lines.append(f'| {name.replace("_", " ")} | {g["kp"]:.3g} | {g["ki"]:.3g} | '
                     f'{g["kd"]:.3g} | {g["derivative_cutoff_hz"]:.3g} | '
                     f'{g.get("kdd", 0.0):.3g} | {row["zeta"]:.3f} | '
                     f'{row["frequency_hz"]:.2f} / {row["pitch"]:g} | {calm_cells} |')
    yaw = report.get('shipped_yaw')
    if yaw:
        lines += ['', f'The yaw loop of the shipped PID, linearised the same way: least damping '
                  f'{yaw["zeta"]:.3f} at {yaw["frequency_hz"]:.2f} Hz; over the plant draws '
                  f'{yaw["over_draws"]["min"]:.3f} / {yaw["over_draws"]["median"]:.3f} / '
                  f'{yaw["over_draws"]["unstable"]}.']
    if report.get('afc_calm'):
        calm = report['afc_calm']
        lines += ['', f'The AFC flown the same way in calm air: swing {calm["swing_rad"]:.1e} '
                  f'rad, decay {calm["decay"]:.2f}.']
    return '\n'.join(lines) + '\n'
