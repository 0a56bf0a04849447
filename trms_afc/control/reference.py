"""
Reference signals per axis, with the derivatives (r, r', r'', r''') the controllers need.

The paper's (21)-(30) need derivatives of the reference one order higher than it states
(model-notes.md). A smooth reference (constant, or a sine inside the rig's range) has exact
ones and is used as it is: shaping it would only delay it (a 3rd-order filter at w lags by
about 3/w seconds, 1.2 s at 2.5 rad/s) for both controllers alike. A step, square or
triangle has none: the shaping filter w^3/(s + w)^3 turns it into a trajectory with
continuous first and second derivatives and a bounded third. Its bandwidth
(``Scenario.prefilter_bandwidth``, the reference generator's ``prefilter_bandwidth``) is a
design choice shared by both controllers: faster means less lag behind the raw reference,
but larger r'' and r''' that ask for more voltage than the rig has.

A triangle is shaped by (3 w^2 s + w^3)/(s + w)^3 instead: the same poles, plus a zero that
takes the ramp lag away (zero error on a ramp), so only its corners are rounded.

The start of a smooth reference (from where the beam is) and any live change of its spec
are blended in by the same filter acting on the difference only, so no jump reaches a
controller. (A sine starting at its zero crossing still has a step in r' of amplitude *
2 pi / period at ``start``: bounded, and in the raw reference too.)
"""

from dataclasses import dataclass
from dataclasses import replace
import math
from typing import Tuple

import numpy as np

from trms_afc.base.fields import check
from trms_afc.base.fields import choice
from trms_afc.base.fields import field_specs
from trms_afc.base.fields import ParamSpec
from trms_afc.base.fields import ranged
from trms_afc.physics.plant import ANGLE_RANGES

KINDS = ('constant', 'step', 'square', 'sine', 'triangle', 'multisine')
SMOOTH_KINDS = ('constant', 'sine', 'multisine')   # exact derivatives: no shaping filter
# The multisine (an identification excitation, ``trms_identify``): these harmonics of
# 1/period, log-spaced so a 20 s period spans 0.05-0.65 Hz (the motor lags' and the beam's
# corners), with Schroeder phases for a low crest factor, scaled so |shape| <= 1.
MULTISINE_HARMONICS = (1, 2, 3, 5, 8, 13)
MULTISINE_PHASES = tuple(-math.pi * k * (k - 1) / len(MULTISINE_HARMONICS)
                         for k in range(1, len(MULTISINE_HARMONICS) + 1))


@dataclass(frozen=True)
class Shaping:
    """The shaping filter of discontinuous references, shared by both controllers."""

    prefilter_bandwidth: float = ranged(2.5, 0.05, 50.0, 'bandwidth of the 3rd-order '
                                                         'reference prefilter [rad/s]')


@dataclass(frozen=True)
class ReferenceSpec:
    """One axis' raw reference: ``offset + amplitude * shape((t - start) / period)`` [rad]."""

    kind: str = choice('constant', KINDS, 'reference shape')
    # amplitude and offset: ranges from the rig's angle range of the axis (``axis_specs``)
    amplitude: float = ranged(0.0, doc='amplitude [rad]')
    period: float = ranged(20.0, 0.1, 3600.0, 'period of square/sine/triangle [s]')
    offset: float = ranged(0.0, doc='offset, also the value before start [rad]')
    start: float = ranged(0.0, 0.0, 3600.0, 'start time [s]; before it the reference is the '
                                            'offset')

    def validate(self, axis: str = 'axis') -> None:
        """Raise ValueError naming the bad field."""
        check(self, axis)


def axis_specs(axis: str, defaults: ReferenceSpec, prefix: str) -> Tuple[ParamSpec, ...]:
    """
    Return the ``ParamSpec`` of each ``ReferenceSpec`` field for ``axis`` (``prefix.field``).

    Amplitude and offset are held to the rig's angle range of the axis
    (``physics.plant.ANGLE_RANGES``); the sum is clamped to it when the reference is made.
    """
    lo, hi = ANGLE_RANGES[axis]
    span = hi - lo
    bounds = {'amplitude': (-span, span), 'offset': (lo, hi)}
    specs = []
    for spec in field_specs(ReferenceSpec, prefix, defaults=defaults):
        name = spec.name.rsplit('.', 1)[-1]
        low, high = bounds.get(name, (spec.min, spec.max))
        text = f'{axis} {spec.description}'
        if name == 'amplitude':
            text += f' (the sum is clamped to [{lo}, {hi}])'
        specs.append(replace(spec, min=low, max=high, description=text))
    return tuple(specs)


def is_smooth(spec: ReferenceSpec, limits: Tuple[float, float]) -> bool:
    """Tell whether ``spec`` has exact derivatives everywhere inside ``limits`` (no clamping)."""
    if spec.kind not in SMOOTH_KINDS:
        return False
    reach = abs(spec.amplitude) if spec.kind in ('sine', 'multisine') else 0.0
    return limits[0] <= spec.offset - reach and spec.offset + reach <= limits[1]


def _multisine(phase: float, order: int) -> float:
    """Return the ``order``-th derivative (per unit of 2 pi phase) of the unscaled sum."""
    total = 0.0
    for k, phi in zip(MULTISINE_HARMONICS, MULTISINE_PHASES):
        total += k ** order * math.sin(2.0 * math.pi * k * phase + phi + order * math.pi / 2)
    return total


# Peak of the unscaled sum over one period (its shape has period 1 in ``phase``).
MULTISINE_PEAK = max(abs(_multisine(i / 4096.0, 0)) for i in range(4096))


def exact_reference(spec: ReferenceSpec, t: float) -> Tuple[float, float, float, float]:
    """Return r, r', r'', r''' at ``t`` of a smooth (``SMOOTH_KINDS``) reference."""
    tau = t - spec.start
    if spec.kind == 'constant' or tau < 0.0:
        return spec.offset, 0.0, 0.0, 0.0
    w = 2.0 * math.pi / spec.period
    a = spec.amplitude
    if spec.kind == 'multisine':
        phase = tau / spec.period
        scale = a / MULTISINE_PEAK
        return (spec.offset + scale * _multisine(phase, 0), scale * w * _multisine(phase, 1),
                scale * w * w * _multisine(phase, 2), scale * w ** 3 * _multisine(phase, 3))
    sin = math.sin(w * tau)
    cos = math.cos(w * tau)
    return spec.offset + a * sin, a * w * cos, -a * w * w * sin, -a * w ** 3 * cos


def triangle_rate(spec: ReferenceSpec, t: float) -> float:
    """Return the slope [rad/s] of a raw triangle at ``t`` (0 before its start)."""
    tau = t - spec.start
    if tau < 0.0:
        return 0.0
    phase = (tau / spec.period) % 1.0
    slope = 4.0 * spec.amplitude / spec.period
    return -slope if 0.25 <= phase < 0.75 else slope


def raw_reference(spec: ReferenceSpec, t: float) -> float:
    """Return the unfiltered reference [rad] at time ``t`` [s]."""
    tau = t - spec.start
    if spec.kind == 'constant' or tau < 0.0:
        return spec.offset
    if spec.kind == 'step':
        return spec.offset + spec.amplitude
    phase = (tau / spec.period) % 1.0
    if spec.kind == 'sine':
        shape = math.sin(2.0 * math.pi * phase)
    elif spec.kind == 'multisine':
        return exact_reference(spec, t)[0]
    elif spec.kind == 'square':
        shape = 1.0 if phase < 0.5 else -1.0
    else:  # triangle: 0 -> 1 -> -1 -> 0 over one period, continuous
        if phase < 0.25:
            shape = 4.0 * phase
        elif phase < 0.75:
            shape = 2.0 - 4.0 * phase
        else:
            shape = 4.0 * phase - 4.0
    return spec.offset + spec.amplitude * shape


class Prefilter:
    """
    Critically damped 3rd-order filter w^3/(s + w)^3 with outputs r, r', r'', r'''.

    Integrated with RK4 on sub-steps of at most ``max_step`` so a late call (long ``dt``)
    stays accurate and stable.
    """

    def __init__(self, bandwidth: float = Shaping.prefilter_bandwidth, initial: float = 0.0,
                 max_step: float = 2e-3, limits: Tuple[float, float] = (-math.inf, math.inf)):
        if not (bandwidth > 0.0 and math.isfinite(bandwidth)):
            raise ValueError(f'prefilter bandwidth must be > 0 rad/s, got {bandwidth}')
        self.bandwidth = float(bandwidth)
        self.max_step = float(max_step)
        self.limits = limits
        self.state = (float(initial), 0.0, 0.0)
        self.jerk = 0.0

    def reset(self, value: float) -> None:
        """Sit at rest at ``value``."""
        self.state = (float(value), 0.0, 0.0)
        self.jerk = 0.0

    def _deriv(self, x, target):
        w = self.bandwidth
        r, dr, ddr = x
        return dr, ddr, w ** 3 * (target - r) - 3.0 * w * w * dr - 3.0 * w * ddr

    def clamp(self, target: float) -> float:
        """Return ``target`` clamped to the limits."""
        return min(max(target, self.limits[0]), self.limits[1])

    def step(self, target: float, dt: float) -> Tuple[float, float, float, float]:
        """Advance by ``dt`` toward ``target`` (clamped to limits); return r, r', r'', r'''."""
        target = self.clamp(target)
        n = max(1, int(math.ceil(dt / self.max_step))) if dt > 0.0 else 0
        h = dt / n if n else 0.0
        x = self.state
        for _ in range(n):
            k1 = self._deriv(x, target)
            k2 = self._deriv([a + 0.5 * h * b for a, b in zip(x, k1)], target)
            k3 = self._deriv([a + 0.5 * h * b for a, b in zip(x, k2)], target)
            k4 = self._deriv([a + h * b for a, b in zip(x, k3)], target)
            x = tuple(a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e)
                      for a, b, c, d, e in zip(x, k1, k2, k3, k4))
        self.state = x
        self.jerk = self._deriv(x, target)[2]
        return x[0], x[1], x[2], self.jerk


class AxisReference:
    """
    One axis' reference: ``sample(t, dt)`` gives r, r', r'', r''' (see the module docstring).

    ``filter`` shapes a reference without exact derivatives; for a smooth one it carries the
    blend from the previous output (start, live changes) toward 0.
    """

    def __init__(self, spec: ReferenceSpec, bandwidth: float = Shaping.prefilter_bandwidth,
                 initial: float = 0.0, limits: Tuple[float, float] = (-math.inf, math.inf)):
        spec.validate()
        self.limits = limits
        # Start from where the beam is (``initial``), not from the raw reference, so the
        # first command has no jump.
        self.filter = Prefilter(bandwidth, initial=initial, limits=limits)
        self._spec = spec
        self._smooth = None     # is_smooth of the spec in use; None: to anchor at next sample
        self._started = False
        self._last = (float(initial), 0.0, 0.0, 0.0)

    @property
    def spec(self) -> ReferenceSpec:
        """Return the raw reference's spec."""
        return self._spec

    @spec.setter
    def spec(self, spec: ReferenceSpec) -> None:
        """Take a new spec, a live change: the next sample goes on from the last output."""
        spec.validate()
        if spec != self._spec:
            self._spec = spec
            self._smooth = None

    def restart(self) -> None:
        """Take a restarted clock (the next ``t`` is near 0): go on from the last output."""
        self._smooth = None

    @property
    def smooth(self) -> bool:
        """Tell whether the current spec is used with its exact derivatives."""
        return is_smooth(self.spec, self.limits)

    def raw(self, t: float) -> float:
        """Return the raw reference at ``t``, clamped to the limits: what the user asked for."""
        return self.filter.clamp(raw_reference(self.spec, t))

    def sample(self, t: float, dt: float) -> Tuple[float, float, float, float]:
        """Advance to ``t`` (``dt`` since the last call); return r, r', r'', r'''."""
        if self._smooth is None:     # the first sample, or a new spec
            self._smooth = self.smooth
            self._anchor(self._smooth, t)
            self._started = True
        smooth = self._smooth
        if smooth:
            exact = exact_reference(self.spec, t)
            blend = self.filter.step(0.0, dt)
            out = tuple(a + b for a, b in zip(exact, blend))
        elif self.spec.kind == 'triangle':
            out = self._ramp_matched(t, dt)
        else:
            out = self.filter.step(raw_reference(self.spec, t), dt)
        self._last = out
        return out

    def _ramp_matched(self, t: float, dt: float) -> Tuple[float, float, float, float]:
        """
        Return y = x + (3/w) x' of the filter's output x: (3 w^2 s + w^3)/(s + w)^3.

        Its derivatives follow from the filter's, the fourth one from the raw slope.
        """
        target = self.filter.clamp(raw_reference(self.spec, t))
        x, dx, ddx, dddx = self.filter.step(target, dt)
        w = self.filter.bandwidth
        lead = 3.0 / w
        rate = triangle_rate(self.spec, t) if target == raw_reference(self.spec, t) else 0.0
        ddddx = w ** 3 * (rate - dx) - 3.0 * w * w * ddx - 3.0 * w * dddx
        y = x + lead * dx
        held = self.filter.clamp(y)
        if held != y:
            return held, 0.0, 0.0, 0.0     # at a limit the reference stands still there
        return y, dx + lead * ddx, ddx + lead * dddx, dddx + lead * ddddx

    def _anchor(self, smooth: bool, t: float) -> None:
        """Restart the filter so that the output goes on from the last one without a jump."""
        if not self._started and not smooth:
            return                  # the filter already starts at ``initial``
        last = self._last
        if smooth:
            exact = exact_reference(self.spec, t)
            self.filter.state = (last[0] - exact[0], last[1] - exact[1], last[2] - exact[2])
        elif self.spec.kind == 'triangle':
            self.filter.state = self._ramp_state(last, t)
        else:
            self.filter.state = tuple(last[:3])

    def _ramp_state(self, last, t: float) -> Tuple[float, float, float]:
        """
        Return the filter state (x, x', x'') whose ramp-matched output is ``last`` (y, y', y'').

        With L = 3/w and x''' = w^3 (T - x) - 3 w^2 x' - 3 w x'' (T the target now), solve
        x + L x' = y, x' + L x'' = y', x'' + L x''' = y''.
        """
        w = self.filter.bandwidth
        lead = 3.0 / w
        target = self.filter.clamp(raw_reference(self.spec, t))
        a = np.array([[1.0, lead, 0.0], [0.0, 1.0, lead],
                      [-lead * w ** 3, -3.0 * lead * w * w, 1.0 - 3.0 * lead * w]])
        b = np.array([last[0], last[1], last[2] - lead * w ** 3 * target])
        return tuple(float(v) for v in np.linalg.solve(a, b))
