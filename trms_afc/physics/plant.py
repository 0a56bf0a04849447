"""
Coupled 2-DOF TRMS plant (pitch psi, yaw phi) as a pure function ``f(t, x, u, w, params)``.

Built from the physical equations (1)-(10) of Zeghlache et al. (2020) as corrected in
``shared/notes/model-notes.md``, not from the paper's (12)-(14). State vector (7 entries)::

    x = (pitch [rad], pitch_rate [rad/s], yaw [rad], yaw_rate [rad/s],
         tau_main [-], tau_tail [-], cross_state [N m])

``tau_*`` are the motor "momentum" states of eq (6); ``cross_state`` is the state z of the
cross-reaction filter (10). The same code runs on floats (one plant, ``math``) and on numpy
arrays (a batch of plants, ``numpy``): pass the module as ``xp``.
"""

from dataclasses import dataclass
from dataclasses import fields
from dataclasses import replace
import functools
import math
from typing import Mapping
from typing import Sequence

import numpy as np

from trms_afc.base.fields import ranged
from trms_afc.base.jit import kernel
from trms_afc.base.lanes import table as lanes_table

STATE_NAMES = ('pitch', 'pitch_rate', 'yaw', 'yaw_rate', 'tau_main', 'tau_tail', 'cross_state')
N_STATES = len(STATE_NAMES)


# The rig's voltage limit on both motors [V] (not stated in the paper): the default of every
# node, scenario and backend.
U_LIMIT = 2.5
# Soft limits of the rig's beam (pitch rests near -0.6 rad, hits stops near +/-1 rad) [rad].
PITCH_RANGE = (-1.0, 1.0)
YAW_RANGE = (-2.8, 2.8)
ANGLE_RANGES = {'pitch': PITCH_RANGE, 'yaw': YAW_RANGE}


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the TRMS (SI units; Table I of the paper unless noted)."""

    I1: float = 6.8e-2          # pitch moment of inertia [kg m^2]
    I2: float = 2.0e-2          # yaw moment of inertia [kg m^2]
    a1: float = 0.0135          # main rotor thrust, quadratic coefficient, eq (2)
    b1: float = 0.0924          # main rotor thrust, linear coefficient, eq (2)
    a2: float = 0.02            # tail rotor: eq (8) prints a1, b1; Table I and (12) give a2, b2
    b2: float = 0.09
    Mg: float = 0.32            # gravity torque amplitude [N m], eq (4)
    B1psi: float = 6e-3         # pitch viscous friction [N m s/rad], eq (3)
    coulomb_pitch: float = 0.0  # pitch Coulomb friction [N m]; none in the paper (notes row 4)
    B1phi: float = 1e-1         # yaw viscous friction [N m s/rad], eq (9)
    coulomb_yaw: float = 0.0    # yaw Coulomb friction [N m]; none in the paper
    # [rad/s] sign() smoothed by tanh(v/width) to keep RK4 smooth; near rest a Coulomb
    # friction F then acts as a viscous term F/width.
    coulomb_velocity: float = 1e-2
    Kgy: float = 0.0163         # gyroscopic coefficient [s/rad], eq (5)
    Kcf: float = 0.05           # centrifugal phi'^2 sin(2 psi) coefficient; the paper's Kgx
    Kcable: float = 0.0         # yaw cable restoring torque [N m/rad]; not in the paper
    k1: float = 1.1             # main motor gain, eq (6)
    T11: float = 1.2            # main motor lag [s]; Table I (the manual has 1.1)
    T10: float = 1.0
    k2: float = 0.8             # tail motor gain
    T21: float = 1.0            # tail motor lag [s]
    T20: float = 1.0
    kc: float = -0.2            # cross-reaction gain, eq (10)
    T0: float = 3.5             # cross-reaction filter zero [s]
    Tp: float = 2.0             # cross-reaction filter pole [s]
    # Input m of (10): M1 [N m] (paper), or tau1 in the manual's machine units, i.e. as a
    # fraction of its steady value at full voltage k1*u_limit/T10 (``cross_input``).
    cross_from_tau: bool = False
    u_limit: float = ranged(U_LIMIT, 0.1, 24.0, 'motor voltage saturation [V]')
    # Mechanical end stops (not in the paper; every rig has them): past an angle the beam
    # meets a stiff, critically damped stop. Outside the driver's soft stops (ANGLE_RANGES).
    end_stops: bool = True
    pitch_stop: float = 1.15     # [rad] symmetric, |pitch| beyond it is on the stop
    yaw_stop: float = 3.0        # [rad]
    stop_stiffness: float = 50.0  # [N m/rad]
    stop_damping_ratio: float = 1.0  # of the stop's spring on each axis' inertia

    def validate(self) -> None:
        """Raise ValueError naming the first parameter that makes the model ill-posed."""
        for name in ('I1', 'I2', 'T11', 'T10', 'T21', 'T20', 'Tp', 'coulomb_velocity',
                     'u_limit', 'pitch_stop', 'yaw_stop', 'stop_stiffness', 'k1'):
            value = getattr(self, name)
            if not _all_lanes(value, lambda v: math.isfinite(v) and v > 0.0):
                raise ValueError(f'plant parameter {name} must be finite and > 0, got {value}')
        for f in fields(self):
            value = getattr(self, f.name)
            if (isinstance(value, (float, np.ndarray))
                    and not _all_lanes(value, math.isfinite)):
                raise ValueError(f'plant parameter {f.name} must be finite, got {value}')


def _all_lanes(value, check) -> bool:
    """Apply ``check`` to a float, or to every entry of an array of lanes."""
    if isinstance(value, np.ndarray):
        return all(check(float(v)) for v in value.ravel())
    return check(value)


@dataclass(frozen=True)
class SimulatedRig:
    """How a simulated rig runs (driver and scenarios alike): its step and its random seed."""

    plant_dt: float = ranged(1e-3, 1e-4, 0.01, 'fixed RK4 step of the simulated plant [s]')
    seed: int = ranged(0, 0, 2 ** 31 - 1, 'seed of turbulence and sensor noise')


PRESETS = {
    # Table I and eqs (1)-(10) as corrected in model-notes.md: no Coulomb friction, the
    # centrifugal term Kcf = Kgx = 0.05 (the B2psi of eq (3)), the cross reaction from M1.
    'paper': PlantParams(),
    # Feedback manual lineage (model-notes rows 2-4): T11 = 1.1, one gyroscopic coefficient
    # Kgy = 0.05 and no sin(2psi) term, Coulomb friction 1e-3 / 1e-2 N m, and the cross
    # reaction driven by tau1 in the manual's own (normalised) units, so at full main voltage
    # its steady torque |kc| = 0.2 N m stays inside the tail's 0.26 N m (notes row 5).
    'manual': PlantParams(T11=1.1, Kgy=0.05, Kcf=0.0, coulomb_pitch=1e-3, coulomb_yaw=1e-2,
                          cross_from_tau=True),
}

SCALABLE = tuple(f.name for f in fields(PlantParams)
                 if f.type in (float, 'float') and f.name != 'u_limit')
# What the Monte Carlo of issue 11 draws (each within +/- a spread, uniformly).
UNCERTAIN = ('I1', 'I2', 'Mg', 'a1', 'b1', 'a2', 'b2', 'k1', 'k2', 'T11', 'T21', 'kc',
             'B1psi', 'B1phi')


def make_params(preset: str = 'paper', scale: Mapping[str, float] = None,
                overrides: Mapping[str, float] = None, base: PlantParams = None) -> PlantParams:
    """
    Return a preset with per-parameter multiplicative ``scale`` and absolute ``overrides``.

    ``base`` (a plant file's parameters, ``plant_file.base``) takes the place of the preset.
    """
    if preset not in PRESETS:
        raise ValueError(f'plant preset {preset!r} unknown; choose one of {sorted(PRESETS)}')
    params = PRESETS[preset] if base is None else base
    known = {f.name for f in fields(PlantParams)}
    changes = {}
    for name, factor in (scale or {}).items():
        if name not in SCALABLE:
            raise ValueError(f'plant scale key {name!r} unknown; allowed: {", ".join(SCALABLE)}')
        changes[name] = getattr(params, name) * float(factor)
    for name, value in (overrides or {}).items():
        if name not in known:
            raise ValueError(f'plant override key {name!r} unknown; allowed: {sorted(known)}')
        changes[name] = value
    params = replace(params, **changes)
    params.validate()
    return params


def stack_params(variants: Sequence[PlantParams]) -> PlantParams:
    """
    Return one PlantParams for a batch of plants (lanes): a field that differs is an array.

    Use with ``Plant(..., lanes=len(variants))``. ``cross_from_tau``, ``u_limit`` and
    ``end_stops`` must agree across the batch.
    """
    if not variants:
        raise ValueError('stack_params needs at least one variant')
    changes = {}
    for f in fields(PlantParams):
        values = [getattr(v, f.name) for v in variants]
        if all(v == values[0] for v in values):
            continue
        if f.name in ('cross_from_tau', 'u_limit', 'end_stops'):
            raise ValueError(f'plant parameter {f.name} must be the same in every lane')
        changes[f.name] = np.array(values, dtype=float)
    return replace(variants[0], **changes)


# The columns of a parameter table (``param_table``): one row per field the kernels read,
# one column per lane. Booleans are 0.0 / 1.0.
TABLE_COLUMNS = ('I1', 'I2', 'a1', 'b1', 'a2', 'b2', 'Mg', 'B1psi', 'coulomb_pitch', 'B1phi',
                 'coulomb_yaw', 'coulomb_velocity', 'Kgy', 'Kcf', 'Kcable', 'k1', 'T11', 'T10',
                 'k2', 'T21', 'T20', 'kc', 'T0', 'Tp', 'cross_from_tau', 'u_limit',
                 'end_stops', 'pitch_stop', 'yaw_stop', 'stop_stiffness',
                 'stop_damping_ratio')
(_I1, _I2, _A1, _B1, _A2, _B2, _MG, _B1PSI, _CPITCH, _B1PHI, _CYAW, _CVEL, _KGY, _KCF,
 _KCABLE, _K1, _T11, _T10, _K2, _T21, _T20, _KC, _T0, _TP, _CROSS_TAU, _ULIM, _STOPS,
 _PSTOP, _YSTOP, _KSTOP, _ZSTOP) = range(len(TABLE_COLUMNS))


def param_table(p: PlantParams, lanes: int = 1) -> np.ndarray:
    """Return the (len(TABLE_COLUMNS), lanes) table the kernels read ``p`` from."""
    return lanes_table(p, TABLE_COLUMNS, lanes)


@functools.lru_cache(maxsize=64)
def _table_of(p: PlantParams) -> np.ndarray:
    return param_table(p, 1)


def table_for(p: PlantParams, lanes: int = 1) -> np.ndarray:
    """Return ``param_table(p, lanes)``, cached for one plant of float fields (read only)."""
    if lanes == 1:
        try:
            return _table_of(p)
        except TypeError:      # a field holds lanes (an array): not hashable
            pass
    return param_table(p, lanes)


@kernel
def rotor_thrust(tau, a, b):
    """Rotor torque M = a*|tau|*tau + b*tau, eqs (2), (8): odd in tau (reversed rotor)."""
    return a * np.abs(tau) * tau + b * tau


@kernel
def saturate_one(u, limit):
    """Clamp one voltage to [-limit, limit]; NaN maps to 0 V so it can never reach a motor."""
    if u != u:
        return 0.0
    return -limit if u < -limit else (limit if u > limit else u)


def saturate(u, limit):
    """Clamp a voltage (or an array of them) as ``saturate_one`` does."""
    if isinstance(u, np.ndarray):
        return np.where(np.isnan(u), 0.0, np.clip(u, -limit, limit))
    return saturate_one(float(u), float(limit))


def cross_input(tau1, m1, p: PlantParams):
    """Return the input m of the cross-reaction filter (10): M1, or normalised tau1."""
    if p.cross_from_tau:
        return tau1 * (p.T10 / (p.k1 * p.u_limit))
    return m1


@kernel
def _stop(angle, rate, stop, inertia, stiffness, damping_ratio):
    """
    Torque [N m] of a mechanical end stop at +/-``stop`` on an axis of ``inertia``.

    Zero inside the stops; past one a spring ``stiffness`` and a damper giving
    ``damping_ratio`` on that inertia push back. A stop only pushes: while the beam leaves
    it faster than the spring relaxes, the damper would pull it back in, so the torque is
    cut to 0 then.
    """
    if not abs(angle) > stop:
        return 0.0
    beyond = angle - stop if angle > stop else angle + stop
    damping = 2.0 * damping_ratio * (stiffness * inertia) ** 0.5
    torque = -stiffness * beyond - damping * rate
    return torque if torque * beyond < 0.0 else 0.0


def stop_torque(angle, rate, stop, inertia, p: PlantParams):
    """End-stop torque [N m] of one axis of ``p`` (``_stop``); floats or lanes."""
    if isinstance(angle, np.ndarray):
        return np.array([_stop(a, r, stop, inertia, p.stop_stiffness, p.stop_damping_ratio)
                         for a, r in zip(angle, np.broadcast_to(rate, angle.shape))])
    return _stop(angle, rate, stop, inertia, p.stop_stiffness, p.stop_damping_ratio)


@kernel
def _rhs(pitch, pitch_rate, yaw, yaw_rate, tau1, tau2, z, u1, u2, w1, w2, p, j):
    """
    Right-hand side dx/dt of lane ``j`` of table ``p``; ``u`` saturated, ``w`` torques [N m].

    Eq (1)-(5) with the notes' physical form: the gyroscopic factor multiplies the whole of
    M1 (eq (13) applies it to the b1 term only), and w1, w2 are torques (eq (13) mixes units).
    """
    sin_pitch = math.sin(pitch)
    cos_pitch = math.cos(pitch)
    m1 = rotor_thrust(tau1, p[_A1, j], p[_B1, j])
    m2 = rotor_thrust(tau2, p[_A2, j], p[_B2, j])
    # Coulomb friction (not in the paper: the paper preset has none, so its tanh is skipped).
    coulomb_pitch = p[_CPITCH, j]
    if coulomb_pitch != 0.0:
        coulomb_pitch = coulomb_pitch * math.tanh(pitch_rate / p[_CVEL, j])
    coulomb_yaw = p[_CYAW, j]
    if coulomb_yaw != 0.0:
        coulomb_yaw = coulomb_yaw * math.tanh(yaw_rate / p[_CVEL, j])
    pitch_acc = (m1 * (1.0 - p[_KGY, j] * yaw_rate * cos_pitch)
                 - p[_MG, j] * sin_pitch
                 - p[_B1PSI, j] * pitch_rate
                 - coulomb_pitch
                 + 2.0 * p[_KCF, j] * yaw_rate * yaw_rate * sin_pitch * cos_pitch
                 + w1) / p[_I1, j]
    # Eq (10) in state form; eq (11) drops the feed-through and decays to zero (notes, item 5).
    if p[_CROSS_TAU, j] != 0.0:
        m_cross = tau1 * (p[_T10, j] / (p[_K1, j] * p[_ULIM, j]))
    else:
        m_cross = m1
    ratio = p[_T0, j] / p[_TP, j]
    reaction = p[_KC, j] * ratio * m_cross + z
    dz = (p[_KC, j] * (1.0 - ratio) * m_cross - z) / p[_TP, j]
    yaw_acc = (m2
               - p[_B1PHI, j] * yaw_rate
               - coulomb_yaw
               - p[_KCABLE, j] * yaw
               - reaction
               + w2) / p[_I2, j]
    if p[_STOPS, j] != 0.0:
        pitch_acc = pitch_acc + _stop(pitch, pitch_rate, p[_PSTOP, j], p[_I1, j],
                                      p[_KSTOP, j], p[_ZSTOP, j]) / p[_I1, j]
        yaw_acc = yaw_acc + _stop(yaw, yaw_rate, p[_YSTOP, j], p[_I2, j],
                                  p[_KSTOP, j], p[_ZSTOP, j]) / p[_I2, j]
    dtau1 = (p[_K1, j] * u1 - p[_T10, j] * tau1) / p[_T11, j]   # eq (6)
    dtau2 = (p[_K2, j] * u2 - p[_T20, j] * tau2) / p[_T21, j]
    return pitch_rate, pitch_acc, yaw_rate, yaw_acc, dtau1, dtau2, dz


@kernel
def _rk4_lane(x, u1, u2, w1, w2, p, j, dt):
    """Advance lane ``j`` of the (7, N) state ``x`` in place by one RK4 step of ``dt``."""
    x0, x1, x2, x3, x4, x5, x6 = x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j], x[6, j]
    h = 0.5 * dt
    a0, a1, a2, a3, a4, a5, a6 = _rhs(x0, x1, x2, x3, x4, x5, x6, u1, u2, w1, w2, p, j)
    b0, b1, b2, b3, b4, b5, b6 = _rhs(x0 + h * a0, x1 + h * a1, x2 + h * a2, x3 + h * a3,
                                      x4 + h * a4, x5 + h * a5, x6 + h * a6,
                                      u1, u2, w1, w2, p, j)
    c0, c1, c2, c3, c4, c5, c6 = _rhs(x0 + h * b0, x1 + h * b1, x2 + h * b2, x3 + h * b3,
                                      x4 + h * b4, x5 + h * b5, x6 + h * b6,
                                      u1, u2, w1, w2, p, j)
    d0, d1, d2, d3, d4, d5, d6 = _rhs(x0 + dt * c0, x1 + dt * c1, x2 + dt * c2, x3 + dt * c3,
                                      x4 + dt * c4, x5 + dt * c5, x6 + dt * c6,
                                      u1, u2, w1, w2, p, j)
    s = dt / 6.0
    x[0, j] = x0 + s * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
    x[1, j] = x1 + s * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
    x[2, j] = x2 + s * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    x[3, j] = x3 + s * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
    x[4, j] = x4 + s * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
    x[5, j] = x5 + s * (a5 + 2.0 * b5 + 2.0 * c5 + d5)
    x[6, j] = x6 + s * (a6 + 2.0 * b6 + 2.0 * c6 + d6)


@kernel
def rk4_lanes(x, u_main, u_tail, w_pitch, w_yaw, p, dt):
    """
    Advance every lane of ``x`` (7, N) in place by one RK4 step; inputs held over it.

    ``u_*`` are the applied voltages, saturated here at each lane's ``u_limit`` (NaN: 0 V);
    ``w_*`` disturbance torques [N m]; all (N,). ``p`` is ``param_table`` (C, N).
    """
    for j in range(x.shape[1]):
        rk4_lane_step(x, j, u_main[j], u_tail[j], w_pitch[j], w_yaw[j], p, dt)


@kernel
def rk4_one(x, u_main, u_tail, w_pitch, w_yaw, p, dt):
    """As ``rk4_lanes`` for a single rig: ``x`` (7, 1), scalar inputs."""
    rk4_lane_step(x, 0, u_main, u_tail, w_pitch, w_yaw, p, dt)


@kernel
def rk4_lane_step(x, j, u_main, u_tail, w_pitch, w_yaw, p, dt):
    """One RK4 step of lane ``j``, the voltages saturated at its ``u_limit`` (NaN: 0 V)."""
    lim = p[_ULIM, j]
    _rk4_lane(x, saturate_one(u_main, lim), saturate_one(u_tail, lim), w_pitch, w_yaw, p, j,
              dt)


@kernel
def rk4_run(x, u_main, u_tail, w_pitch, w_yaw, p, dt, out):
    """
    Advance the one-rig state ``x`` (7, 1) by len(u_main) RK4 steps; ``out`` (7, K + 1).

    Step k holds ``u_*[k]`` and ``w_*[k]`` (``rk4_lane_step``); ``out[:, k]`` is the state
    after k steps.
    """
    for i in range(7):
        out[i, 0] = x[i, 0]
    for k in range(u_main.shape[0]):
        rk4_lane_step(x, 0, u_main[k], u_tail[k], w_pitch[k], w_yaw[k], p, dt)
        for i in range(7):
            out[i, k + 1] = x[i, 0]


def integrate(x0: Sequence, u: np.ndarray, w: np.ndarray, p: PlantParams, dt: float):
    """
    Return the states (7, K + 1) of one rig from ``x0`` under K steps of ``dt`` [s].

    ``u`` (2, K) are the voltages of each step (saturated here), ``w`` (2, K) the disturbance
    torques [N m]; the same RK4 step as ``Plant.step`` (``rk4_run``).
    """
    x = np.array(x0, dtype=float).reshape(N_STATES, 1)
    u = np.ascontiguousarray(u, dtype=float)
    w = np.ascontiguousarray(w, dtype=float)
    out = np.empty((N_STATES, u.shape[1] + 1))
    rk4_run(x, u[0], u[1], w[0], w[1], table_for(p, 1), float(dt), out)
    return out


@kernel
def rhs_lanes(x, u_main, u_tail, w_pitch, w_yaw, p):
    """Return dx/dt (7, N) of every lane (``_rhs``); inputs (N,) already saturated."""
    out = np.empty_like(x)
    for j in range(x.shape[1]):
        d = _rhs(x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j], x[6, j],
                 u_main[j], u_tail[j], w_pitch[j], w_yaw[j], p, j)
        for i in range(7):
            out[i, j] = d[i]
    return out


def _as_lanes(x, u, w):
    """Return x (7, N) and u, w as (N,) arrays from floats or lanes."""
    xs = np.array(np.broadcast_arrays(*[np.asarray(v, dtype=float) for v in x]), dtype=float)
    scalar = xs.ndim == 1
    xs = xs.reshape(N_STATES, -1)
    n = xs.shape[1]
    ins = [np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float), (n,)))
           for v in (*u, *w)]
    return xs, ins, scalar


def derivatives(t, x: Sequence, u: Sequence, w: Sequence, p: PlantParams, xp=math):
    """
    Right-hand side dx/dt of the plant (``_rhs``); ``u`` already saturated, ``w`` torques.

    Floats give a tuple of floats; (N,) arrays (lanes) a tuple of (N,) arrays. ``xp`` is
    not used (kept for callers written for the numpy core: the kernel takes either).
    """
    xs, (u1, u2, w1, w2), scalar = _as_lanes(x, u, w)
    d = rhs_lanes(xs, u1, u2, w1, w2, table_for(p, xs.shape[1]))
    return tuple(float(v) for v in d[:, 0]) if scalar else tuple(d)


def rk4_step(t, x, u, w, p: PlantParams, dt, xp=math):
    """Advance the plant by one fixed RK4 step of ``dt`` seconds; inputs held over the step."""
    xs, (u1, u2, w1, w2), scalar = _as_lanes(x, u, w)
    xs = np.ascontiguousarray(xs)
    rk4_lanes(xs, u1, u2, w1, w2, table_for(p, xs.shape[1]), float(dt))
    return tuple(float(v) for v in xs[:, 0]) if scalar else tuple(xs)


class Plant:
    """
    A stateful wrapper: holds x and t, saturates inputs, steps with RK4 at ``dt``.

    With ``lanes=N`` it holds N plants (each state entry an (N,) array, ``params`` possibly
    from ``stack_params``) and steps them together. Either way the step is the kernel
    ``rk4_lanes`` on a (7, N) state (N = 1 for one rig).
    """

    def __init__(self, params: PlantParams = None, dt: float = 1e-3, x0: Sequence = None,
                 lanes: int = None):
        self.params = params or PRESETS['paper']
        self.params.validate()
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f'plant step dt must be > 0, got {dt}')
        self.dt = float(dt)
        self.lanes = None if lanes is None else int(lanes)
        self.table = table_for(self.params, self.lanes or 1)
        self._state = np.zeros((N_STATES, self.lanes or 1))
        self.reset(x0)

    @property
    def x(self) -> tuple:
        """Return the state: 7 floats, or 7 (N,) arrays (copies) for lanes."""
        if self.lanes is None:
            return tuple(self._state[:, 0].tolist())
        return tuple(self._state.copy())

    @x.setter
    def x(self, x0: Sequence) -> None:
        if len(x0) != N_STATES:
            raise ValueError(f'x0 must have {N_STATES} entries, got {len(x0)}')
        for i, v in enumerate(x0):
            self._state[i] = np.asarray(v, dtype=float)

    def kernel_state(self) -> np.ndarray:
        """Return the (7, N) state the kernels advance in place (not a copy)."""
        return self._state

    def step(self, u_main, u_tail, w_pitch=0.0, w_yaw=0.0) -> tuple:
        """Apply saturated voltages and disturbance torques for one step; return the state."""
        if self.lanes is None:
            rk4_one(self._state, float(u_main), float(u_tail), float(w_pitch), float(w_yaw),
                    self.table, self.dt)
        else:
            n = self.lanes
            rk4_lanes(self._state, *[np.ascontiguousarray(np.broadcast_to(
                np.asarray(v, dtype=float), (n,))) for v in (u_main, u_tail, w_pitch, w_yaw)],
                self.table, self.dt)
        self.t += self.dt
        return self.x

    def reset(self, x0: Sequence = None) -> None:
        """Return to rest (or to ``x0``) at t = 0."""
        self.t = 0.0
        self.x = x0 if x0 is not None else (0.0,) * N_STATES


def rotor_for_thrust(torque: float, a: float, b: float) -> float:
    """Return the rotor state tau whose thrust ``rotor_thrust(tau, a, b)`` is ``torque``."""
    sign = 1.0 if torque >= 0.0 else -1.0
    return sign * (-b + math.sqrt(b * b + 4.0 * a * abs(torque))) / (2.0 * a)


def hover_voltage(pitch: float, p: PlantParams = PRESETS['paper']) -> float:
    """Return the main voltage holding ``pitch`` [rad]: M1 = Mg sin(psi), u1 = tau1*T10/k1."""
    return rotor_for_thrust(p.Mg * math.sin(pitch), p.a1, p.b1) * p.T10 / p.k1


def batch_state(n: int) -> list:
    """Rest state for a batch of ``n`` plants: 7 arrays of (n,) zeros."""
    return [np.zeros(n) for _ in range(N_STATES)]
