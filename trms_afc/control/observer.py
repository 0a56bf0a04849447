"""
Estimate an angle's rate and acceleration without differentiating it twice.

The AFC's sliding variable s = e'' + 2*lambda*e' + lambda^2*e (19)-(20) needs e'', i.e. the
beam's angular acceleration. Twice-differenced encoder counts are useless (one count over 2 ms
squared is about 400 rad/s^2). Instead a linear observer of a triple integrator
(y''' = unknown, bounded) is driven by the measured angle: with all three poles at
-``bandwidth`` its gains are 3w, 3w^2, w^3. Quantisation noise reaches the acceleration
estimate low-passed at w, and the estimate lags the true acceleration by about 3/w seconds.

The angle may be a float (one rig) or an array of shape (N,) (N lanes, ``trms_afc.lanes``):
the state is then a tuple of three (N,) arrays.
"""

import math

import numpy as np

from trms_afc.base.jit import kernel


@kernel
def observe(values, started, j, angle, dt, bandwidth, max_step):
    """
    Correct lane ``j`` of ``values`` (3, N: angle, rate, acceleration) with a new ``angle``.

    ``started[j]`` 0: the lane starts at rest at ``angle``. Sub-steps of at most
    ``max_step`` keep a late sample (long ``dt``) as accurate as a punctual one.
    """
    if started[j] == 0.0:
        values[0, j] = angle
        values[1, j] = 0.0
        values[2, j] = 0.0
        started[j] = 1.0
        return
    w = bandwidth
    l1 = 3.0 * w
    l2 = 3.0 * w * w
    l3 = math.pow(w, 3.0)
    n = max(1, int(math.ceil(dt / max_step))) if dt > 0.0 else 0
    h = dt / n if n else 0.0
    y = values[0, j]
    dy = values[1, j]
    ddy = values[2, j]
    for _ in range(n):
        err = angle - y
        y, dy, ddy = (y + h * (dy + l1 * err),
                      dy + h * (ddy + l2 * err),
                      ddy + h * (l3 * err))
    values[0, j] = y
    values[1, j] = dy
    values[2, j] = ddy


@kernel
def observe_lanes(values, started, angle, dt, bandwidth, max_step):
    """Correct every lane (``observe``); ``angle`` and ``bandwidth`` are (N,)."""
    for j in range(values.shape[1]):
        observe(values, started, j, angle[j], dt, bandwidth[j], max_step)


def max_step_for(bandwidth, max_step: float = 2e-3) -> float:
    """Return the sub-step [s]: forward Euler needs w*h well below 1, so 0.2/w at most."""
    return min(float(max_step), 0.2 / float(np.max(bandwidth)))


class AccelerationObserver:
    """Third-order observer: ``update(angle, dt)`` returns (angle, rate, acceleration)."""

    def __init__(self, bandwidth: float = 25.0, max_step: float = 2e-3, lanes: int = None,
                 values: np.ndarray = None, started: np.ndarray = None):
        """
        Observe one rig, or ``lanes`` of them.

        ``values`` (3, N) and ``started`` (N,) may be given: views into the state an axis
        keeps in one buffer (``ControllerAxis``); they are reset here.
        """
        if not (np.all(np.asarray(bandwidth) > 0.0) and np.all(np.isfinite(bandwidth))):
            raise ValueError(f'observer bandwidth must be > 0 rad/s, got {bandwidth}')
        if lanes is None and isinstance(bandwidth, np.ndarray):
            lanes = bandwidth.size
        self.lanes = lanes
        n = lanes or 1
        # A float, or one bandwidth per lane (an (N,) array).
        self.bandwidth = (np.array(bandwidth, dtype=float) if isinstance(bandwidth, np.ndarray)
                          else float(bandwidth))
        self.bandwidths = np.ascontiguousarray(np.broadcast_to(
            np.asarray(bandwidth, dtype=float), (n,)))
        self.max_step = max_step_for(bandwidth, max_step)
        # The kernels' state: angle, rate, acceleration; started is 1.0 once a lane has a
        # sample (a float, so that it can live in an axis' float buffer).
        self.values = np.zeros((3, n)) if values is None else values
        self.started = np.zeros(n) if started is None else started
        self.values[:] = 0.0
        self.started[:] = 0.0

    def reset(self) -> None:
        """Restart from the next sample."""
        self.started[:] = 0.0

    @property
    def state(self):
        """Return (angle, rate, acceleration), floats or (N,) arrays; None before a sample."""
        if not self.started.any():
            return None
        if self.lanes is None:
            return tuple(self.values[:, 0].tolist())
        return tuple(self.values.copy())

    def update(self, angle, dt: float):
        """Correct with a new angle sample taken ``dt`` [s] after the last one."""
        if self.lanes is None and np.ndim(angle) > 0:     # lanes given by the first sample
            self.__init__(self.bandwidth, self.max_step, lanes=np.size(angle))
        if self.lanes is None:
            observe(self.values, self.started, 0, float(angle), float(dt),
                    self.bandwidths[0], self.max_step)
        else:
            observe_lanes(self.values, self.started, np.asarray(angle, dtype=float),
                          float(dt), self.bandwidths, self.max_step)
        return self.state
