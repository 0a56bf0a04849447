"""
The compiled closed loop: sensing, controller, command delay and plant steps in one kernel.

``run_steps`` does, for plant steps k0 .. k1 - 1 and for every lane, what
``closed_loop._closed_loop`` describes: at each control tick (k a multiple of ``every``) it
senses the plant (``sensing.encoder_angle``, ``sensing.rate_step``), steps the controller of
each axis (``afc._afc_lane`` or ``pid._pid_lane``, inputs screened by ``axis.inputs_ok``),
queues the saturated command ``delay`` ticks and logs one row; then it advances the plant
(``plant.rk4_lane_step``) by one step under the held voltages and the given disturbance.
The same kernels step one rig in the ROS nodes; what is not a function of the plant state
(wind, jerks, sensor noise, references) is computed beforehand, by its own kernels, for a
whole segment.

It returns early when the log is full, so that the caller folds the log into the metrics.
"""

import math


from trms_afc.base.jit import kernel
from trms_afc.control.afc import _afc_lane
from trms_afc.control.afc import afc_views
from trms_afc.control.afc import TERM_NAMES as AFC_TERMS
from trms_afc.control.axis import inputs_ok
from trms_afc.control.pid import _pid_lane
from trms_afc.control.pid import pid_views
from trms_afc.control.pid import TERM_NAMES as PID_TERMS
from trms_afc.physics.plant import rk4_lane_step
from trms_afc.physics.plant import saturate_one
from trms_afc.physics.sensing import encoder_angle
from trms_afc.physics.sensing import rate_step

AFC, PID = 0, 1
# Rows of the log, in the order of ``closed_loop.SERIES``.
(LOG_T, LOG_REF_PITCH, LOG_REF_YAW, LOG_RAW_PITCH, LOG_RAW_YAW, LOG_PITCH, LOG_YAW,
 LOG_PITCH_MEAS, LOG_YAW_MEAS, LOG_U_MAIN, LOG_U_TAIL, LOG_W_PITCH, LOG_W_YAW, LOG_WIND_SPEED,
 LOG_S_PITCH, LOG_S_YAW) = range(16)
# Rows of the controllers' terms tables, by name so that they follow the terms' order.
AFC_S, AFC_U_A, AFC_U_R, AFC_U_P, AFC_U_LEAD, AFC_U = (
    AFC_TERMS.index(name) for name in ('s', 'u_a', 'u_r', 'u_p', 'u_lead', 'u'))
PID_U_P, PID_U_I, PID_U_D, PID_U_LEAD, PID_U = (
    PID_TERMS.index(name) for name in ('u_p', 'u_i', 'u_d', 'u_lead', 'u'))


@kernel
def _axis_step(kind, afc, pid, angle, r0, r1, r2, dt, j):
    """
    Step one axis of lane ``j``; return (command, s or NaN, 1 if rejected, 0 if non-finite).

    ``afc`` / ``pid`` are the axis' ``afc_views`` / ``pid_views``. The command is saturated
    by the controller (NaN: 0 V); the last flag says whether what it saturated, the sum of
    its terms, was finite.
    """
    rejected = 0
    if kind == AFC:
        theta, eps_hat, observed, started, gains, u_limit, adapting, max_step, terms, \
            lagged = afc
        if inputs_ok(angle, r0, r1, r2, dt):
            _afc_lane(angle, r0, r1, r2, dt, theta, eps_hat, observed, started, gains,
                      u_limit, adapting, max_step, terms, j, lagged)
        else:
            rejected = 1
        raw = (terms[AFC_U_A, j] + terms[AFC_U_R, j] + terms[AFC_U_P, j]
               + terms[AFC_U_LEAD, j])
        return terms[AFC_U, j], terms[AFC_S, j], rejected, math.isfinite(raw)
    integral, history, time_constants, gains, u_limit, adapting, terms, lagged = pid
    if inputs_ok(angle, r0, r1, r2, dt):
        _pid_lane(angle, r0, r1, dt, integral, history, time_constants[j], gains, u_limit,
                  adapting, terms, j, lagged)
    else:
        rejected = 1
    raw = (terms[PID_U_P, j] + terms[PID_U_I, j] + terms[PID_U_D, j]
           + terms[PID_U_LEAD, j])
    return terms[PID_U, j], math.nan, rejected, math.isfinite(raw)


@kernel
def run_steps(k0, k1, n_steps, every, plant_dt, ctrl_dt, x, table, d0, disturbance, tick0,
              sensing, noise, rates, rate_time_constant, references, kind, afc, pid, u_limit,
              queue, carry, finite, rejected, log, row):
    """
    Run plant steps ``k0`` .. ``k1`` - 1, and the last tick at ``n_steps``; return (k, row).

    ``x`` (7, N) and ``table`` are the plant's (``plant.param_table``). ``disturbance`` (3,
    S, N) holds the wind speed and the pitch and yaw torques (wind plus jerks) of the plant
    steps from ``d0`` on. Tick-indexed inputs start at tick ``tick0``: ``noise`` (T, 2, N)
    the encoder jitter draws, ``references`` (T, 11) the time of the tick, r, r', r'', r'''
    of pitch, the same of yaw, the raw pitch and yaw references. ``sensing`` is (ideal,
    noise_std, resolution); ``rates`` the rate histories (2, N) of pitch and yaw, with their
    time constant (N,). ``afc`` / ``pid`` hold the buffers of both axes (pitch, yaw:
    ``ControllerAxis.pack``) of the controller ``kind``, zero buffers of the same shape for
    the other kind; ``u_limit`` [V] is the motors' own saturation. ``queue`` (D + 1, 2, N)
    holds the commands not yet applied, a ring whose oldest slot is ``carry[0, 0]``;
    ``carry`` (6, N) also the held voltages (rows 1, 2), the last torques (3, 4) and wind
    speed (5). ``finite`` (N,) tells whether every command was finite before its
    saturation, ``rejected`` (2,) counts the samples each axis refused. ``log`` (16, L, N)
    gets rows from ``row`` on; the run stops before a tick that would overfill it. Returns
    the next plant step and the next log row.
    """
    lanes = x.shape[1]
    slots = queue.shape[0]
    afc_pitch, afc_yaw = afc_views(afc[0]), afc_views(afc[1])
    pid_pitch, pid_yaw = pid_views(pid[0]), pid_views(pid[1])
    ideal = sensing[0] != 0.0
    k = k0
    while k < k1:
        if k % every == 0:
            m = k // every - tick0
            ref = references[m]
            head = int(carry[0, 0])
            tail = (head + slots - 1) % slots
            for j in range(lanes):
                pitch = x[0, j]
                yaw = x[2, j]
                if ideal:
                    pitch_m = pitch
                    yaw_m = yaw
                else:
                    pitch_m = encoder_angle(pitch, noise[m, 0, j], sensing[1], sensing[2])
                    yaw_m = encoder_angle(yaw, noise[m, 1, j], sensing[1], sensing[2])
                    rate_step(rates[0], j, pitch_m, ctrl_dt, rate_time_constant[j])
                    rate_step(rates[1], j, yaw_m, ctrl_dt, rate_time_constant[j])
                u_main, s_pitch, bad, ok_pitch = _axis_step(
                    kind, afc_pitch, pid_pitch, pitch_m, ref[1], ref[2], ref[3], ctrl_dt, j)
                rejected[0] += bad
                u_tail, s_yaw, bad, ok_yaw = _axis_step(
                    kind, afc_yaw, pid_yaw, yaw_m, ref[5], ref[6], ref[7], ctrl_dt, j)
                rejected[1] += bad
                finite[j] = finite[j] and ok_pitch and ok_yaw
                queue[tail, 0, j] = saturate_one(u_main, u_limit)
                queue[tail, 1, j] = saturate_one(u_tail, u_limit)
                carry[1, j] = queue[head, 0, j]
                carry[2, j] = queue[head, 1, j]
                log[LOG_T, row, j] = ref[0]
                log[LOG_REF_PITCH, row, j] = ref[1]
                log[LOG_REF_YAW, row, j] = ref[5]
                log[LOG_RAW_PITCH, row, j] = ref[9]
                log[LOG_RAW_YAW, row, j] = ref[10]
                log[LOG_PITCH, row, j] = pitch
                log[LOG_YAW, row, j] = yaw
                log[LOG_PITCH_MEAS, row, j] = pitch_m
                log[LOG_YAW_MEAS, row, j] = yaw_m
                log[LOG_U_MAIN, row, j] = carry[1, j]
                log[LOG_U_TAIL, row, j] = carry[2, j]
                log[LOG_W_PITCH, row, j] = carry[3, j]
                log[LOG_W_YAW, row, j] = carry[4, j]
                log[LOG_WIND_SPEED, row, j] = carry[5, j]
                log[LOG_S_PITCH, row, j] = s_pitch
                log[LOG_S_YAW, row, j] = s_yaw
            carry[0, 0] = (head + 1) % slots
            row += 1
        if k == n_steps:
            return k + 1, row
        i = k - d0
        for j in range(lanes):
            carry[3, j] = disturbance[1, i, j]
            carry[4, j] = disturbance[2, i, j]
            carry[5, j] = disturbance[0, i, j]
            rk4_lane_step(x, j, carry[1, j], carry[2, j], carry[3, j], carry[4, j], table,
                          plant_dt)
        k += 1
        if k % every == 0 and row == log.shape[1]:
            break
    return k, row
