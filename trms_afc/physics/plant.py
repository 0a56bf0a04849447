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
import math
from typing import Mapping
from typing import Sequence

import numpy as np

from trms_afc.base.fields import ranged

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

    Use with ``xp=numpy`` (``Plant(..., lanes=len(variants))``). ``cross_from_tau``,
    ``u_limit`` and ``end_stops`` must agree across the batch.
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


def rotor_thrust(tau, a, b):
    """Rotor torque M = a*|tau|*tau + b*tau, eqs (2), (8): odd in tau (reversed rotor)."""
    return a * abs(tau) * tau + b * tau


def saturate(u, limit):
    """Clamp a voltage to [-limit, limit]; NaN maps to 0 V so it can never reach a motor."""
    if isinstance(u, np.ndarray):
        return np.where(np.isnan(u), 0.0, np.clip(u, -limit, limit))
    if u != u:
        return 0.0
    return -limit if u < -limit else (limit if u > limit else u)


def cross_input(tau1, m1, p: PlantParams):
    """Return the input m of the cross-reaction filter (10): M1, or normalised tau1."""
    if p.cross_from_tau:
        return tau1 * (p.T10 / (p.k1 * p.u_limit))
    return m1


def stop_torque(angle, rate, stop, inertia, p: PlantParams):
    """
    Torque [N m] of a mechanical end stop at +/-``stop`` on an axis of ``inertia``.

    Zero inside the stops; past one a spring ``stop_stiffness`` and a damper giving
    ``stop_damping_ratio`` on that inertia push back (floats or lanes alike). A stop only
    pushes: while the beam leaves it faster than the spring relaxes, the damper would pull
    it back in, so the torque is cut to 0 then.
    """
    over = abs(angle) > stop
    if not (over.any() if isinstance(over, np.ndarray) else over):
        return 0.0              # the common case, and cheap for a batch
    beyond = (angle - stop) * (angle > stop) + (angle + stop) * (angle < -stop)
    damping = 2.0 * p.stop_damping_ratio * (p.stop_stiffness * inertia) ** 0.5
    torque = -p.stop_stiffness * beyond - damping * rate * over
    return torque * (torque * beyond < 0.0)


def derivatives(t, x: Sequence, u: Sequence, w: Sequence, p: PlantParams, xp=math):
    """
    Right-hand side dx/dt of the plant; ``u`` already saturated, ``w`` torques [N m].

    Eq (1)-(5) with the notes' physical form: the gyroscopic factor multiplies the whole of
    M1 (eq (13) applies it to the b1 term only), and w1, w2 are torques (eq (13) mixes units).
    (The factor 2 of sin 2psi = 2 sin cos is applied first and -z + a is written a - z: the
    same doubles, one array operation fewer each in lanes mode.)
    """
    pitch, pitch_rate, yaw, yaw_rate, tau1, tau2, z = x
    u1, u2 = u
    w1, w2 = w
    sin_pitch = xp.sin(pitch)
    cos_pitch = xp.cos(pitch)
    m1 = rotor_thrust(tau1, p.a1, p.b1)
    m2 = rotor_thrust(tau2, p.a2, p.b2)
    pitch_acc = (m1 * (1.0 - p.Kgy * yaw_rate * cos_pitch)
                 - p.Mg * sin_pitch
                 - p.B1psi * pitch_rate
                 - p.coulomb_pitch * xp.tanh(pitch_rate / p.coulomb_velocity)
                 + 2.0 * p.Kcf * yaw_rate * yaw_rate * sin_pitch * cos_pitch
                 + w1) / p.I1
    # Eq (10) in state form; eq (11) drops the feed-through and decays to zero (notes, item 5).
    m_cross = cross_input(tau1, m1, p)
    ratio = p.T0 / p.Tp
    reaction = p.kc * ratio * m_cross + z
    dz = (p.kc * (1.0 - ratio) * m_cross - z) / p.Tp
    yaw_acc = (m2
               - p.B1phi * yaw_rate
               - p.coulomb_yaw * xp.tanh(yaw_rate / p.coulomb_velocity)
               - p.Kcable * yaw
               - reaction
               + w2) / p.I2
    if p.end_stops:
        pitch_acc = pitch_acc + stop_torque(pitch, pitch_rate, p.pitch_stop, p.I1, p) / p.I1
        yaw_acc = yaw_acc + stop_torque(yaw, yaw_rate, p.yaw_stop, p.I2, p) / p.I2
    dtau1 = (p.k1 * u1 - p.T10 * tau1) / p.T11   # eq (6)
    dtau2 = (p.k2 * u2 - p.T20 * tau2) / p.T21
    return (pitch_rate, pitch_acc, yaw_rate, yaw_acc, dtau1, dtau2, dz)


def _ahead(x, h, k):
    """
    Return the RK4 stage point x + h*k.

    For floats, a tuple (unrolled); for lanes, one (7, N) array (a handful of numpy calls
    in place of 14): per entry the same two IEEE operations.
    """
    if isinstance(x, np.ndarray):
        return x + h * np.array(k)
    x0, x1, x2, x3, x4, x5, x6 = x
    k0, k1, k2, k3, k4, k5, k6 = k
    return (x0 + h * k0, x1 + h * k1, x2 + h * k2, x3 + h * k3, x4 + h * k4, x5 + h * k5,
            x6 + h * k6)


def _combine(x, s, k1, k2, k3, k4):
    """Return the RK4 update x + s*(k1 + 2 k2 + 2 k3 + k4) (tuple, or (7, N) for lanes)."""
    if isinstance(x, np.ndarray):
        return tuple(x + s * (np.array(k1) + 2.0 * np.array(k2) + 2.0 * np.array(k3)
                              + np.array(k4)))
    return tuple(xi + s * (a + 2.0 * b + 2.0 * c + d)
                 for xi, a, b, c, d in zip(x, k1, k2, k3, k4))


def rk4_step(t, x, u, w, p: PlantParams, dt, xp=math):
    """Advance the plant by one fixed RK4 step of ``dt`` seconds; inputs held over the step."""
    if xp is np:
        x = np.array(x)                # (7, N): the stage sums run on one array
    k1 = derivatives(t, x, u, w, p, xp)
    h = 0.5 * dt
    k2 = derivatives(t + h, _ahead(x, h, k1), u, w, p, xp)
    k3 = derivatives(t + h, _ahead(x, h, k2), u, w, p, xp)
    k4 = derivatives(t + dt, _ahead(x, dt, k3), u, w, p, xp)
    return _combine(x, dt / 6.0, k1, k2, k3, k4)


class Plant:
    """
    A stateful wrapper: holds x and t, saturates inputs, steps with RK4 at ``dt``.

    With ``lanes=N`` it holds N plants (each state entry an (N,) array, ``params`` possibly
    from ``stack_params``) and steps them together with ``xp=numpy``.
    """

    def __init__(self, params: PlantParams = None, dt: float = 1e-3, x0: Sequence = None,
                 lanes: int = None):
        self.params = params or PRESETS['paper']
        self.params.validate()
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f'plant step dt must be > 0, got {dt}')
        self.dt = float(dt)
        self.lanes = None if lanes is None else int(lanes)
        self._xp = math if lanes is None else np
        self.reset(x0)
        if len(self.x) != N_STATES:
            raise ValueError(f'x0 must have {N_STATES} entries, got {len(self.x)}')

    def step(self, u_main, u_tail, w_pitch=0.0, w_yaw=0.0) -> tuple:
        """Apply saturated voltages and disturbance torques for one step; return the state."""
        lim = self.params.u_limit
        u = (saturate(u_main, lim), saturate(u_tail, lim))
        self.x = rk4_step(self.t, self.x, u, (w_pitch, w_yaw), self.params, self.dt, self._xp)
        self.t += self.dt
        return self.x

    def reset(self, x0: Sequence = None) -> None:
        """Return to rest (or to ``x0``) at t = 0."""
        self.t = 0.0
        x0 = x0 if x0 is not None else (0.0,) * N_STATES
        if self.lanes is None:
            self.x = tuple(float(v) for v in x0)
        else:
            self.x = tuple(np.broadcast_to(np.asarray(v, dtype=float), (self.lanes,)).copy()
                           for v in x0)


def hover_voltage(pitch: float, p: PlantParams = PRESETS['paper']) -> float:
    """Return the main voltage holding ``pitch`` [rad]: M1 = Mg sin(psi), u1 = tau1*T10/k1."""
    torque = p.Mg * math.sin(pitch)
    # Invert the odd thrust curve a|tau|tau + b tau = torque.
    sign = 1.0 if torque >= 0.0 else -1.0
    tau = sign * (-p.b1 + math.sqrt(p.b1 * p.b1 + 4.0 * p.a1 * abs(torque))) / (2.0 * p.a1)
    return tau * p.T10 / p.k1


def batch_state(n: int) -> list:
    """Rest state for a batch of ``n`` plants (use with ``xp=numpy``)."""
    return [np.zeros(n) for _ in range(N_STATES)]
