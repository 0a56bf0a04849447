"""
What every controller shares: the axis base (input screening), the two-axis wrapper, gains.

An axis runs on floats (one rig) or, built with ``lanes=N``, on arrays of shape (N,): N
independent rigs stepped at once by the same kernel (used by
``simulation.closed_loop.simulate_batch``). The kernels screen the inputs per lane
(``inputs_ok``). In lanes mode a gain may also be an (N,) array: one gain per lane (the
tuner evaluates a whole population of gains at once that way).
"""

from collections.abc import Sequence
from dataclasses import fields
import math

import numpy as np

from trms_afc.base.fields import ranged
from trms_afc.base.jit import kernel
from trms_afc.base.lanes import lane_count
from trms_afc.base.lanes import table as gains_table
from trms_afc.physics.plant import U_LIMIT


class ControllerAxis:
    """
    What the AFC and PID axes share.

    A subclass sets ``Gains`` (the dataclass of its gains), ``Terms`` (the dataclass of its
    terms, ``saturated`` last), the rows of its buffer (``PACK_ROWS``; ``GAINS_ROWS``,
    ``TERMS_ROWS``: the table its kernels write the terms to, one row per field of ``Terms``;
    ``U_ROW`` in it), its kernels ``one_kernel`` (one rig) and ``lanes_kernel``, its
    ``GAIN_COLUMNS`` and the ``ESTIMATOR_GAIN`` whose change restarts its estimator
    (``_new_estimator``); ``_bind_states`` names its states' rows. In ``advance(angle,
    (r, r', r''), dt)`` a sample with a non-finite input is not used (``inputs_ok``); the
    axis then holds its last command (0 V before the first good sample) and its states
    untouched, and counts it in ``rejected_inputs``. ``u`` and ``last`` read the table: the
    terms are made into a ``Terms`` only when asked for.

    Everything a kernel reads or writes (states, gains, terms and the settings ``u_limit``,
    ``adapting``, ``rejected_inputs``) lives in one float buffer ``_pack`` (rows, N), the
    arrays being views into it: the cost of a call into a compiled kernel grows with each
    argument (``benchmarks/control_step.py`` times it), so one rig's step passes one buffer
    instead of a dozen arrays and floats.
    The settings rows are read at column 0; the subclass names them (``*_ROW``).
    """

    Gains = None
    Terms = None
    PACK_ROWS = 0
    GAINS_ROWS = TERMS_ROWS = slice(0, 0)
    U_ROW = 0
    U_LIMIT_ROW = ADAPTING_ROW = REJECTED_ROW = 0
    GAIN_COLUMNS = ()
    ESTIMATOR_GAIN = ''
    one_kernel = None
    lanes_kernel = None
    _last = None
    _pack = None
    _gains = None
    gains = None
    lanes = None

    def __init__(self, gains=None, u_limit: float = U_LIMIT, lanes: int = None):
        self.gains = gains or self.Gains()
        self.gains.validate()
        self.lanes = lane_count(lanes)
        n = self.lanes or 1
        self._pack = np.zeros((self.PACK_ROWS, n))
        self._gains = self._pack[self.GAINS_ROWS]
        self._gains[:] = gains_table(self.gains, self.GAIN_COLUMNS, n)
        self._terms = self._pack[self.TERMS_ROWS]
        self._bind_states()
        self._new_estimator()
        self.u_limit = u_limit
        self.adapting = True

    @property
    def pack(self) -> np.ndarray:
        """Return the axis' kernel buffer (rows, N), in place (``*_views`` reads it)."""
        return self._pack

    @property
    def u_limit(self) -> float:
        """Return the saturation of the command [V]."""
        return float(self._pack[self.U_LIMIT_ROW, 0])

    @u_limit.setter
    def u_limit(self, value: float) -> None:
        self._pack[self.U_LIMIT_ROW] = float(value)

    @property
    def adapting(self) -> bool:
        """Tell whether adaptation (AFC) or integration (PID) runs."""
        return bool(self._pack[self.ADAPTING_ROW, 0] != 0.0)

    @adapting.setter
    def adapting(self, value: bool) -> None:
        self._pack[self.ADAPTING_ROW] = 1.0 if value else 0.0

    @property
    def rejected_inputs(self) -> int:
        """Return how many samples (lanes counted one by one) were refused so far."""
        return int(self._pack[self.REJECTED_ROW, 0])

    @rejected_inputs.setter
    def rejected_inputs(self, value: int) -> None:
        self._pack[self.REJECTED_ROW] = float(value)

    def _bind_states(self) -> None:
        raise NotImplementedError

    def _new_estimator(self) -> None:
        raise NotImplementedError

    def set_gains(self, gains) -> None:
        """
        Change gains live (validated first); the adaptive / integral states are kept.

        A new estimator bandwidth (``ESTIMATOR_GAIN``) restarts the estimator.
        """
        gains.validate()
        restart = np.any(getattr(gains, self.ESTIMATOR_GAIN)
                         != getattr(self.gains, self.ESTIMATOR_GAIN))
        self.gains = gains
        self._gains[:] = gains_table(gains, self.GAIN_COLUMNS, self.lanes or 1)
        if restart:
            self._new_estimator()

    def advance(self, angle, ref, dt: float) -> None:
        """Take one control step on the measured ``angle`` and (r, r', r''); floats or lanes."""
        if self.lanes is None:
            self.one_kernel(float(angle), float(ref[0]), float(ref[1]), float(ref[2]),
                            float(dt), self._pack)
        else:
            n = self.lanes
            a, r0, r1, r2 = (np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float),
                                                                  (n,)))
                             for v in (angle, ref[0], ref[1], ref[2]))
            self.lanes_kernel(a, r0, r1, r2, float(dt), self._pack)
        self.terms_written()

    def step(self, angle, ref, dt: float):
        """Advance by one control step, then return the terms of it (``last``)."""
        self.advance(angle, ref, dt)
        return self.last

    @property
    def u(self):
        """Return the last command [V] (a float, or (N,) for lanes)."""
        row = self._terms[self.U_ROW]
        return float(row[0]) if self.lanes is None else row.copy()

    @property
    def last(self):
        """Return the terms of the last step (floats, or (N,) arrays for lanes)."""
        if self._last is None:
            t = self._terms
            if self.lanes is None:
                terms = self.Terms(*t[:, 0].tolist())
                terms.saturated = bool(terms.saturated)
            else:
                t = t.copy()
                terms = self.Terms(*t[:-1], t[-1] != 0.0)
            self._last = terms
        return self._last

    def terms_written(self) -> None:
        """Tell the axis that its kernels wrote new terms (``last`` is made again)."""
        self._last = None


class LastTerms(Sequence):
    """The terms of the last step of each axis, made when one is read (``last``)."""

    __slots__ = ('_axes',)

    def __init__(self, axes):
        self._axes = axes

    def __getitem__(self, index):
        return self._axes[index].last

    def __len__(self) -> int:
        return len(self._axes)


def check_gains(gains, label: str, may_be_zero) -> None:
    """
    Raise ValueError naming the first gain of ``gains`` (a dataclass) that is not usable.

    Every gain must be finite and > 0; those named in ``may_be_zero`` may also be 0 (a term
    switched off).
    """
    for f in fields(gains):
        value = getattr(gains, f.name)
        zero_ok = f.name in may_be_zero
        # A gain may be an array of lanes (one gain per rig of a batch): every entry counts.
        entries = value.ravel() if isinstance(value, np.ndarray) else (value,)
        for v in entries:
            if not (math.isfinite(v) and (v >= 0.0 if zero_ok else v > 0.0)):
                raise ValueError(f'{label}.{f.name} must be finite and '
                                 f'{">= 0" if zero_ok else "> 0"}, got {v}')


@kernel
def inputs_ok(angle, r0, r1, r2, dt):
    """
    Tell whether an axis may use this sample.

    A NaN or inf angle, reference or dt must never reach the output or the adaptive states.
    """
    return (math.isfinite(angle) and math.isfinite(r0) and math.isfinite(r1)
            and math.isfinite(r2) and math.isfinite(dt) and dt >= 0.0)


def rotor_lead_field(description: str):
    """Return a controller's ``rotor_lead`` gain [s] (``rotor_lead_step``; 0: no stage)."""
    return ranged(0.0, 0.0, 5.0, description)


def rotor_lead_filter_field(description: str):
    """Return a controller's ``rotor_lead_filter`` gain [s] (``rotor_lead_step``)."""
    return ranged(0.1, 0.005, 5.0, description)


@kernel
def rotor_lead_step(u, lagged, j, lead, lead_filter, dt):
    """
    Return ``u`` [V] through the lead-lag (1 + lead*p)/(1 + lead_filter*p); advance its state.

    Written as u*lead/lead_filter + (1 - lead/lead_filter)*x, with x = ``lagged[j]`` the
    first-order lag of u by lead_filter [s] (backward Euler, exact in steady state for
    any dt, so late or skipped ticks don't bias it). lead = 0 returns u unchanged; x
    follows u even then, so that a lead switched on live starts without a kick. A
    non-finite u leaves x as it was.
    """
    x = lagged[j]
    if dt > 0.0 and math.isfinite(u):
        lagged[j] = x + dt / (lead_filter + dt) * (u - x)
    if lead == 0.0:
        return u
    ratio = lead / lead_filter
    return ratio * u + (1.0 - ratio) * x


class TwoAxisController:
    """
    Two independent single-axis controllers (pitch, yaw), no decoupling.

    An axis is a ``ControllerAxis``: ``advance`` / ``step(angle, (r, r', r''), dt)``, ``u``,
    ``last``, ``reset()`` and an ``adapting`` flag; its kernels screen the inputs
    (``inputs_ok``).
    """

    kind = ''
    # A kernel that steps both axes of one rig in one call (``*_pair``), set by a subclass.
    pair_kernel = None

    def __init__(self, pitch_axis, yaw_axis):
        self.axes = (pitch_axis, yaw_axis)
        one_rig = pitch_axis.lanes is None and yaw_axis.lanes is None
        self._pair = type(self).pair_kernel if one_rig else None

    def reset(self) -> None:
        """Zero the adaptive / integral states of both axes."""
        for axis in self.axes:
            axis.reset()

    def restart_estimators(self) -> None:
        """Restart every axis' rate / acceleration estimator, keeping the adaptive states."""
        for axis in self.axes:
            axis.estimator().reset()

    def set_u_limit(self, u_limit: float) -> None:
        """Saturate both axes at ``u_limit`` [V] from the next step on; states are kept."""
        for axis in self.axes:
            axis.u_limit = float(u_limit)

    def freeze(self, frozen: bool) -> None:
        """Stop (or resume) adaptation and integration, e.g. while measurements are stale."""
        for axis in self.axes:
            axis.adapting = not frozen

    def step(self, pitch: float, yaw: float, ref_pitch, ref_yaw, dt: float):
        """
        Return ((u_main, u_tail) [V], (pitch_terms, yaw_terms)).

        The terms are made when read (``LastTerms``): read them before the next step.
        """
        pitch_axis, yaw_axis = self.axes
        if self._pair is None:
            pitch_axis.advance(pitch, ref_pitch, dt)
            yaw_axis.advance(yaw, ref_yaw, dt)
            return (pitch_axis.u, yaw_axis.u), LastTerms(self.axes)
        # One rig: both axes in one kernel call, the same steps as ``advance``.
        u = self._pair(float(pitch), float(ref_pitch[0]), float(ref_pitch[1]),
                       float(ref_pitch[2]), float(yaw), float(ref_yaw[0]), float(ref_yaw[1]),
                       float(ref_yaw[2]), float(dt), pitch_axis._pack, yaw_axis._pack)
        pitch_axis.terms_written()
        yaw_axis.terms_written()
        return u, LastTerms(self.axes)
