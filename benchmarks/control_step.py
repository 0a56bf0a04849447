"""
Control-step cost: ``Controller.step`` of the AFC and the PID against simple-pid.

All three see the same sequence: prefiltered references of both axes (``AxisReference``) and
encoder-quantised angles that follow them with a slowly varying error, so every call does a
normal step (no saturation shortcuts, no rejected inputs). Each call is timed alone with
``time.perf_counter_ns`` after a warm-up; the timer's own cost is measured by timing an empty
call and reported beside (not subtracted). simple-pid runs two ``simple_pid.PID`` (pitch and
yaw, the shipped PID gains and the same voltage limits) on the same errors with the same dt,
so each row is the cost of one control step of both axes.

Two more rows time empty compiled functions, to show what a call into numba costs by
itself: one with an axis' data passed one by one (the 14 arguments of ``afc._afc_lane``
without its lane index: five floats, six arrays, two floats and a bool) and one with the 11
of the one-rig pair (``afc_pair``: nine floats and two buffers).
"""

import gc
import math
import time
from typing import Dict

import numpy as np
from simple_pid import PID

from benchmarks.stats import percentiles
from trms_afc.base.jit import kernel
from trms_afc.control import afc
from trms_afc.control import pid
from trms_afc.control.reference import AxisReference
from trms_afc.control.reference import ReferenceSpec
from trms_afc.physics.sensing import quantise
from trms_afc.physics.sensing import SensingParams

DT = 2e-3          # [s] the control period of the experiments
# Goals of issue 12, on the medians.
GOAL_RATIO = 2.0       # AFC step <= 2 x the simple-pid step
GOAL_PID_RATIO = 1.0   # PID step <= the simple-pid step


def input_sequence(n: int, seed: int = 5):
    """Return n (pitch, yaw, ref_pitch, ref_yaw) samples as Python floats and tuples."""
    rng = np.random.default_rng(seed)
    res = SensingParams().resolution
    refs = (AxisReference(ReferenceSpec('sine', 0.25, 10.0, 0.1)),
            AxisReference(ReferenceSpec('triangle', 0.8, 12.0)))
    out = []
    for k in range(n):
        t = k * DT
        rp = refs[0].sample(t, DT)[:3]
        ry = refs[1].sample(t, DT)[:3]
        ep = 0.05 * math.sin(0.9 * t) + 3e-4 * rng.standard_normal()
        ey = 0.03 * math.cos(0.7 * t) + 3e-4 * rng.standard_normal()
        out.append((quantise(rp[0] - ep, res), quantise(ry[0] - ey, res), rp, ry))
    return out


def _time_calls(call, inputs, warmup: int):
    clock = time.perf_counter_ns
    for args in inputs[:warmup]:
        call(*args)
    samples = []
    append = samples.append
    for args in inputs[warmup:]:
        t0 = clock()
        call(*args)
        append(clock() - t0)
    return samples


@kernel
def _empty_14(a, b, c, d, e, theta, eps_hat, observed, started, gains, u_limit, adapting,
              max_step, terms):
    return 0.0


@kernel
def _empty_11(a, b, c, d, e, f, g, h, dt, pack_a, pack_b):
    return 0.0


def _dispatch_rows(inputs, warmup: int):
    """Time empty kernels with an axis' arguments one by one, and with the pair's."""
    arrays = [np.zeros((25, 1)), np.zeros(1), np.zeros((3, 1)), np.zeros(1),
              np.zeros((13, 1)), np.zeros((11, 1))]
    packs = np.zeros((afc.PACK_ROWS, 1)), np.zeros((afc.PACK_ROWS, 1))

    def fourteen(p, y, rp, ry):
        return _empty_14(p, rp[0], rp[1], rp[2], DT, *arrays[:5], 2.5, True, DT, arrays[5])

    def eleven(p, y, rp, ry):
        return _empty_11(p, rp[0], rp[1], rp[2], y, ry[0], ry[1], ry[2], DT, *packs)

    return {'empty_kernel_14_args': _time_calls(fourteen, inputs, warmup),
            'empty_kernel_11_args': _time_calls(eleven, inputs, warmup)}


def _simple_pid_pair():
    gains = pid.default_gains()
    out = []
    for g in (gains.pitch, gains.yaw):
        out.append(PID(g.kp, g.ki, g.kd, setpoint=0.0, sample_time=None,
                       output_limits=(-2.5, 2.5)))
    return out


def run(n_calls: int = 20000, warmup: int = 2000) -> Dict[str, object]:
    """Time every controller on the same ``n_calls`` samples; return the summary dict."""
    inputs = input_sequence(n_calls + warmup)
    results = {}

    ctrl = afc.AfcTwoAxisController()
    results['afc'] = _time_calls(lambda p, y, rp, ry: ctrl.step(p, y, rp, ry, DT), inputs,
                                 warmup)
    axis = afc.AfcAxis(afc.default_gains().pitch)
    results['afc_one_axis'] = _time_calls(lambda p, y, rp, ry: axis.step(p, rp, DT), inputs,
                                          warmup)
    ctrl_pid = pid.PidTwoAxisController()
    results['pid'] = _time_calls(lambda p, y, rp, ry: ctrl_pid.step(p, y, rp, ry, DT), inputs,
                                 warmup)
    sp_pitch, sp_yaw = _simple_pid_pair()

    def simple(p, y, rp, ry):
        sp_pitch.setpoint = rp[0]
        sp_yaw.setpoint = ry[0]
        return sp_pitch(p, dt=DT), sp_yaw(y, dt=DT)

    results['simple_pid'] = _time_calls(simple, inputs, warmup)
    results['timer_overhead'] = _time_calls(lambda p, y, rp, ry: None, inputs, warmup)
    results.update(_dispatch_rows(inputs, warmup))
    gc.collect()

    summary = {name: percentiles(v, 1e-3) for name, v in results.items()}
    afc_median = summary['afc']['median']
    ratio = afc_median / summary['simple_pid']['median']
    pid_ratio = summary['pid']['median'] / summary['simple_pid']['median']
    return {
        'unit': 'us per call (both axes unless noted)',
        'calls': n_calls, 'warmup': warmup, 'dt': DT,
        'rows': summary,
        'afc_over_simple_pid': ratio,
        'pid_over_simple_pid': pid_ratio,
        'goals': [
            {'name': 'AFC step / simple-pid step', 'target': f'<= {GOAL_RATIO:g}x',
             'measured': f'{ratio:.1f}x ({afc_median:.1f} us)', 'met': ratio <= GOAL_RATIO},
            {'name': 'PID step / simple-pid step', 'target': f'<= {GOAL_PID_RATIO:g}x',
             'measured': f'{pid_ratio:.1f}x ({summary["pid"]["median"]:.1f} us)',
             'met': pid_ratio <= GOAL_PID_RATIO},
        ],
    }
