"""
Wind on the TRMS: mean speed + Dryden turbulence + 1-cosine gusts, and Test 5 jerks.

Speeds become pitch and yaw torques through drag, ``w = 0.5*rho*Cd*A*V*|V|*lever``, on the
main and tail shields (model-notes.md, "Wind"). The Dryden longitudinal component uses the
MIL-F-8785C low-altitude forms with frozen turbulence at the mean speed.

A ``WindModel`` built with a sequence of N seeds runs N turbulence streams at once (lanes,
``trms_afc.lanes``): speeds and torques are then (N,) arrays; the schedule is shared.
"""

from dataclasses import dataclass
from dataclasses import field
import math
from typing import Sequence
from typing import Tuple
from typing import Union

import numpy as np

from trms_afc.base.fields import check
from trms_afc.base.fields import ranged
from trms_afc.base.jit import kernel
from trms_afc.base.lanes import NoiseStream
from trms_afc.base.lanes import seed_streams

FT_PER_M = 1.0 / 0.3048


def dryden_low_altitude(height_m: float, w20_mps: float) -> Tuple[float, float]:
    """
    Longitudinal turbulence (sigma_u [m/s], L_u [m]) of MIL-F-8785C below 1000 ft.

    sigma_w = 0.1*W20, sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4,
    L_u = h / (0.177 + 0.000823 h)^1.2, with h in feet (the exponents are the usual port bug).
    """
    if height_m <= 0.0:
        raise ValueError(f'height_m must be > 0, got {height_m}')
    h_ft = height_m * FT_PER_M
    base = 0.177 + 0.000823 * h_ft
    sigma_u = 0.1 * w20_mps / base ** 0.4
    length_u = h_ft / base ** 1.2 / FT_PER_M
    return sigma_u, length_u


@dataclass
class Gust:
    """A discrete 1-cosine gust, V = Vm/2*(1 - cos(pi*x/dm)), over x in [0, 2*dm]."""

    time: float                 # start [s]
    speed: float = ranged(1.5, 0.0, 10.0, 'peak added speed of a ~/gust [m/s]')
    length: float = ranged(2.0, 0.05, 50.0,
                           'half length of a ~/gust [m] (duration 2 length / mean speed)')

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range field."""
        check(self, 'gust')

    def describe(self) -> str:
        """Say what this gust is, for a user."""
        return f'gust of +{self.speed:g} m/s over 2 x {self.length:g} m at t={self.time:.2f} s'


@dataclass
class Jerk:
    """A short half-sine torque pulse on both axes (the paper's Test 5 'jerk')."""

    time: float                 # start [s]
    pitch_torque: float = ranged(0.15, -1.0, 1.0, 'peak pitch torque of a ~/jerk [N m]')
    yaw_torque: float = ranged(0.08, -1.0, 1.0, 'peak yaw torque of a ~/jerk [N m]')
    duration: float = ranged(0.2, 0.01, 5.0, 'duration of a ~/jerk half-sine pulse [s]')

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range field."""
        check(self, 'jerk')

    def describe(self) -> str:
        """Say what this jerk is, for a user."""
        return (f'jerk of ({self.pitch_torque:g}, {self.yaw_torque:g}) N m for '
                f'{self.duration:g} s at t={self.time:.2f} s')


@dataclass
class WindChange:
    """From ``time`` on, the fan's mean speed is ``mean_speed`` (a scenario's schedule)."""

    time: float                 # [s]
    mean_speed: float = ranged(3.8, 0.0, 10.0, 'mean speed of the fan from a ~/change [m/s]')

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range field."""
        check(self, 'wind change')


# The fields of WindParams a user may set live (nodes, scenario files); the others are rig
# constants (drag coefficient, shield areas and levers, air density).
WIND_LIVE = ('mean_speed', 'turbulence_intensity', 'direction_deg', 'height', 'ramp_time')


@dataclass
class WindParams:
    """Wind model parameters (SI)."""

    mean_speed: float = ranged(3.8, 0.0, 10.0, 'mean speed of the fan when on [m/s]')
    turbulence_intensity: float = ranged(0.65, 0.0, 3.0, 'scale on the Dryden turbulence sigma')
    height: float = ranged(1.0, 0.05, 100.0, 'height above the floor for the Dryden forms [m]')
    direction_deg: float = ranged(45.0, -360.0, 360.0,
                                  '0: all on the main shield (pitch), 90: all on the tail')
    rho: float = ranged(1.2, 0.5, 2.0, 'air density [kg/m^3]')
    cd: float = ranged(1.1, 0.0, 3.0, 'drag coefficient of the shields')
    main_area: float = ranged(0.0715, 0.0, 1.0, 'main shield projected area [m^2] (0.17 N m '
                                                'at 3.8 m/s)')
    main_lever: float = ranged(0.25, 0.0, 2.0, 'lever of the main shield [m]')
    tail_area: float = ranged(0.031, 0.0, 1.0, 'tail shield projected area [m^2]')
    tail_lever: float = ranged(0.25, 0.0, 2.0, 'lever of the tail shield [m]')
    pitch_sign: float = -1.0        # the fan pushes the beam down (the harder case)
    yaw_sign: float = 1.0
    ramp_time: float = ranged(2.0, 0.0, 60.0, 'smooth ramp-in/out time when switched [s]')
    gusts: list = field(default_factory=list)

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range parameter."""
        check(self, 'wind')

    def describe(self, on: bool) -> str:
        """Say what switching the fan ``on`` (or off) does, for a user."""
        return (f'wind {"on" if on else "off"} (mean {self.mean_speed:g} m/s), ramping over '
                f'{self.ramp_time:g} s')


def drag_row(p: WindParams) -> np.ndarray:
    """Return the drag factors the kernels read (``DRAG_COLUMNS``) of ``p``."""
    d = math.radians(p.direction_deg)
    return np.array([0.5 * p.rho * p.cd, p.pitch_sign, p.main_area, p.main_lever,
                     abs(math.cos(d)), p.yaw_sign, p.tail_area, p.tail_lever,
                     abs(math.sin(d))])


DRAG_COLUMNS = ('half_rho_cd', 'pitch_sign', 'main_area', 'main_lever', 'main_share',
                'yaw_sign', 'tail_area', 'tail_lever', 'tail_share')


@kernel
def drag_one(speed, drag):
    """Pitch and yaw torques [N m] of one wind ``speed`` [m/s] (``drag_row`` factors)."""
    q = drag[0] * speed * abs(speed)
    return (drag[1] * q * drag[2] * drag[3] * drag[4],
            drag[5] * q * drag[6] * drag[7] * drag[8])


def drag_torques(speed: float, p: WindParams) -> Tuple[float, float]:
    """Pitch and yaw torques [N m] of a wind ``speed`` [m/s] (or (N,) speeds) through drag."""
    drag = drag_row(p)
    if isinstance(speed, np.ndarray):
        out = np.array([drag_one(float(v), drag) for v in speed.ravel()]).reshape(
            speed.shape + (2,))
        return out[..., 0], out[..., 1]
    return drag_one(float(speed), drag)


@kernel
def smooth_ramp(x):
    """0 before 0, 1 after 1, a raised cosine between: continuous in value and slope."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * x))


@kernel
def gust_one(start, peak, length, t, mean_speed):
    """Return the speed [m/s] a gust (start [s], peak [m/s], length [m]) adds at ``t``."""
    x = (t - start) * mean_speed
    if x <= 0.0 or x >= 2.0 * length:
        return 0.0
    return 0.5 * peak * (1.0 - math.cos(math.pi * x / length))


@kernel
def fan_level(level, t):
    """Return the fan's level (0 off, 1 on) at ``t``; ``level`` as in ``wind_steps``."""
    frac = 1.0 if level[2] <= 0.0 else smooth_ramp((t - level[1]) / level[2])
    target = 1.0 if level[0] != 0.0 else 0.0
    return level[3] + (target - level[3]) * frac


@kernel
def wind_steps(turbulence, noise, times, a, b, mean_speed, v_ref, gusts, level, drag,
               speeds, w_pitch, w_yaw):
    """
    Advance the turbulence (N,) over the steps at ``times`` (K,); fill speeds and torques.

    ``noise`` (K, N) are the standard normal draws, ``a``, ``b`` the Gauss-Markov
    coefficients, ``gusts`` (G, 3) rows of (start, peak, length), ``level`` the fan's
    switch (enabled, switch time, ramp time, level at the switch), ``drag`` a ``drag_row``;
    speeds and torques are (K, N).
    """
    for i in range(times.shape[0]):
        t = times[i]
        scale = fan_level(level, t)
        for j in range(turbulence.shape[0]):
            speed, w_pitch[i, j], w_yaw[i, j] = _wind_lane(
                turbulence, j, noise[i, j], t, scale, a, b, mean_speed, v_ref, gusts, drag)
            speeds[i, j] = speed


@kernel
def _wind_lane(turbulence, j, noise, t, scale, a, b, mean_speed, v_ref, gusts, drag):
    """Advance lane ``j``'s turbulence by one step at ``t``; return (speed, w_pitch, w_yaw)."""
    turbulence[j] = a * turbulence[j] + b * noise
    # Gusts are bursts of the fan: they scale with it, and vanish when it is off.
    speed = mean_speed + turbulence[j]
    for g in range(gusts.shape[0]):
        speed += gust_one(gusts[g, 0], gusts[g, 1], gusts[g, 2], t, v_ref)
    speed *= scale
    w_pitch, w_yaw = drag_one(speed, drag)
    return speed, w_pitch, w_yaw


@kernel
def wind_one(turbulence, noise, t, a, b, mean_speed, v_ref, gusts, level, drag):
    """``wind_steps`` for one rig and one step, without arrays in or out (the driver's)."""
    return _wind_lane(turbulence, 0, noise, t, fan_level(level, t), a, b, mean_speed, v_ref,
                      gusts, drag)


class WindModel:
    """
    Stateful, seeded wind: call ``step(t, dt)`` once per plant step.

    Turbulence is the first-order Dryden longitudinal filter H(s) = sigma*sqrt(2L/(pi V))
    / (1 + (L/V) s), discretised exactly as a Gauss-Markov process, so its stationary standard
    deviation is sigma at any step size. ``seed``: an int, or N ints for N lanes.
    """

    def __init__(self, params: WindParams = None, seed: Union[int, Sequence[int]] = 0):
        self.enabled = False
        self._t_on = 0.0
        self._level_at_switch = 0.0
        self.set_params(params or WindParams())
        generators, self.lanes = seed_streams(seed)
        self._noise = NoiseStream(generators, self.lanes, 1)
        self._turbulence = np.zeros(self.lanes or 1)   # the kernels' state [m/s]
        self._set_gusts(list(self.params.gusts))
        self.speed = 0.0
        self.torques = (0.0, 0.0)

    def set_params(self, params: WindParams) -> None:
        """Change the wind live (validated first); turbulence state and schedule are kept."""
        params.validate()
        self.params = params
        # Dryden scales at the mean speed (frozen turbulence); below 0.1 m/s keep L/V finite.
        self._v_ref = max(params.mean_speed, 0.1)
        sigma, self._length_u = dryden_low_altitude(params.height, self._v_ref)
        self.sigma_u = sigma * params.turbulence_intensity
        self._drag = drag_row(params)
        self._dt_cached = None
        self._update_level()

    def set_enabled(self, enabled: bool, t: float) -> None:
        """Switch the fan on (ramping in from the current level) or off (ramping out)."""
        if bool(enabled) != self.enabled:
            self._level_at_switch = fan_level(self._level, float(t))
            self.enabled = bool(enabled)
            self._t_on = t
            self._update_level()

    def add_gust(self, gust: Gust) -> None:
        """Schedule a 1-cosine gust; ValueError if ``MAX_PENDING`` are already pending."""
        check_room(self._gusts, 'gusts')
        self._set_gusts(self._gusts + [gust])

    def _set_gusts(self, gusts) -> None:
        # The kernels' copy is made when the list changes, not at every plant step.
        self._gusts = gusts
        self._gust_rows = np.array([(g.time, g.speed, g.length) for g in gusts],
                                   dtype=float).reshape(-1, 3)

    def _update_level(self) -> None:
        """Make the fan's switch as ``wind_steps`` reads it (``level``), once per change."""
        self._level = np.array([1.0 if self.enabled else 0.0, self._t_on,
                                self.params.ramp_time, self._level_at_switch])

    def advance(self, times: np.ndarray, dt: float):
        """
        Take one step of ``dt`` at each of ``times`` (K,); return speeds and torques.

        Returns (speed, w_pitch, w_yaw), each (K, N) (N = 1 for one rig): what ``step``
        would give at each of the times in turn.
        """
        a, b = self._coefficients(dt)
        count = times.shape[0]
        out = np.empty((3, count, self._turbulence.shape[0]))
        wind_steps(self._turbulence, self._noise.take(count)[:, 0, :], times, a, b,
                   self.params.mean_speed, self._v_ref, self._gust_rows, self._level,
                   self._drag, out[0], out[1], out[2])
        if count:
            self._drop_passed_gusts(times[-1])
            last = out[:, -1, 0] if self.lanes is None else out[:, -1, :].copy()
            self.speed = float(last[0]) if self.lanes is None else last[0]
            self.torques = ((float(last[1]), float(last[2])) if self.lanes is None
                            else (last[1], last[2]))
        return out[0], out[1], out[2]

    def step(self, t: float, dt: float) -> Tuple[float, float]:
        """Advance by ``dt`` and return the (pitch, yaw) torques [N m] at time ``t``."""
        if self.lanes is not None:
            self.advance(np.array([float(t)]), dt)
            return self.torques
        # One rig, once per plant step in the driver: no arrays made, the same arithmetic.
        a, b = self._coefficients(dt)
        speed, w_pitch, w_yaw = wind_one(self._turbulence, self._noise.next()[0], float(t), a,
                                         b, self.params.mean_speed, self._v_ref,
                                         self._gust_rows, self._level, self._drag)
        self._drop_passed_gusts(t)
        self.speed = speed
        self.torques = (w_pitch, w_yaw)
        return self.torques

    def _coefficients(self, dt: float) -> Tuple[float, float]:
        """Return the Gauss-Markov (a, b) of a step ``dt``, computed once per ``dt``."""
        if dt != self._dt_cached:
            a = math.exp(-dt * self._v_ref / self._length_u)
            self._dt_cached = dt
            self._coeffs = (a, self.sigma_u * math.sqrt(1.0 - a * a))
        return self._coeffs

    def _drop_passed_gusts(self, t: float) -> None:
        # A gust that has passed is dropped: every step would otherwise visit it again.
        if self._gusts:
            left = [g for g in self._gusts if (t - g.time) * self._v_ref < 2.0 * g.length]
            if len(left) != len(self._gusts):
                self._set_gusts(left)


# Gusts (or jerks) scheduled or under way at once; a storm of ~/gust calls beyond it is
# refused, so it cannot make each plant step visit thousands of them.
MAX_PENDING = 8


def check_room(pending: list, what: str) -> None:
    """Raise ValueError, naming ``what``, if ``pending`` holds ``MAX_PENDING`` already."""
    if len(pending) >= MAX_PENDING:
        raise ValueError(f'{len(pending)} {what} are already scheduled or under way (at most '
                         f'{MAX_PENDING}); try again when one has passed')


def gust_speed(g: Gust, t: float, mean_speed: float) -> float:
    """Return the speed [m/s] gust ``g`` adds at ``t`` (frozen turbulence: x = V*(t - t0))."""
    return gust_one(g.time, g.speed, g.length, float(t), float(mean_speed))


def jerk_table(jerks) -> np.ndarray:
    """Return ``jerks`` as the kernels read them: (time, pitch, yaw torques, duration) rows."""
    return np.array([(j.time, j.pitch_torque, j.yaw_torque, j.duration) for j in jerks],
                    dtype=float).reshape(-1, 4)


@kernel
def jerk_one(table, t):
    """Sum of the half-sine pulses (pitch, yaw) [N m] of a ``jerk_table`` active at ``t``."""
    w_pitch = 0.0
    w_yaw = 0.0
    for i in range(table.shape[0]):
        x = (t - table[i, 0]) / table[i, 3]
        if 0.0 < x < 1.0:
            shape = math.sin(math.pi * x)
            w_pitch += table[i, 1] * shape
            w_yaw += table[i, 2] * shape
    return w_pitch, w_yaw


def jerk_torques(jerks, t: float) -> Tuple[float, float]:
    """Sum of the half-sine jerk pulses (pitch, yaw) [N m] active at ``t``."""
    return jerk_one(jerk_table(jerks), float(t))


@kernel
def jerk_chunk(table, times):
    """Return ``jerk_one`` at each of ``times`` (K,): (K, 2) pitch and yaw torques [N m]."""
    out = np.empty((times.shape[0], 2))
    for i in range(times.shape[0]):
        out[i, 0], out[i, 1] = jerk_one(table, times[i])
    return out
