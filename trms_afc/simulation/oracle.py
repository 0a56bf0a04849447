"""
The best a clairvoyant input could do over a window of a run: what the rig's authority allows.

A controller is held to the raw reference; part of its error no controller could avoid
with +/-``u_limit`` volts, rotors that lag and the wind. To say how much, ``best_inputs``
takes the state a controller's run reached at a window's start and searches, with scipy's
L-BFGS-B, for the voltages (held over ``segment`` seconds each, within the limit) that
minimise the squared raw-reference error over the window. That input knows the plant, the
wind and the reference in advance and sees the true state, which no controller does: the
error it leaves is a floor for every controller from that state, up to the search finding
its optimum (it starts from each scenario controller's own voltages; the README's Table III
section gives the runs, with a finer ``segment`` and a longer window beside them). Before
the window the controller's run is replayed exactly, so no input acts on a step before it
is asked for.

``python -m trms_afc.simulation.oracle --scenario NAME --window START END`` prints it.
"""

import argparse
import math
import sys
import time
from dataclasses import dataclass
from dataclasses import field
from typing import Dict
from typing import List
from typing import Optional
from typing import Sequence
from typing import Tuple

import numpy as np

from trms_afc.physics.plant import integrate
from trms_afc.physics.plant import N_STATES
from trms_afc.physics.plant import U_LIMIT
from trms_afc.simulation import experiments
from trms_afc.simulation import monte_carlo
from trms_afc.simulation.closed_loop import disturbance_segments
from trms_afc.simulation.closed_loop import scenario_plant
from trms_afc.simulation.closed_loop import RECOVERY_GOAL
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate

# Forward-difference step of the gradient [V]: far above round-off of the sums, far below
# any voltage that matters.
GRADIENT_STEP = 1e-6


@dataclass(frozen=True)
class Window:
    """The stretch of a run the input is chosen for: ticks in (start, end], in seconds."""

    start: float
    end: float
    segment: float = 0.1        # [s] each voltage is held this long

    def validate(self, sc: Scenario) -> None:
        """Raise ValueError naming what is wrong for a run of ``sc``."""
        if not 0.0 <= self.start < self.end <= sc.duration:
            raise ValueError(f'window must satisfy 0 <= start < end <= {sc.duration:g} s, '
                             f'got {self.start:g} .. {self.end:g}')
        periods = self.segment / sc.control_period
        if not (periods >= 1.0 - 1e-9 and abs(periods - round(periods)) < 1e-6):
            raise ValueError(f'segment must be a whole number of control periods '
                             f'({sc.control_period:g} s), got {self.segment:g} s')
        if self.end - self.start < self.segment:
            raise ValueError(f'window {self.start:g} .. {self.end:g} s is shorter than one '
                             f'segment ({self.segment:g} s)')


@dataclass
class Replay:
    """A controller's run re-integrated from its applied voltages, per plant step."""

    controller: str
    states: np.ndarray          # (7, K + 1) plant states after each step
    voltages: np.ndarray        # (2, K) applied voltages
    torques: np.ndarray         # (2, K) disturbance torques [N m]
    series: Dict[str, np.ndarray]   # the run's log, one sample per control tick
    every: int                  # plant steps per control tick
    rmse_raw: float = math.nan  # [rad] the run's own metric (``closed_loop.finish``)


@dataclass
class Best:
    """What ``best_inputs`` found; squared errors are summed over the window's ticks."""

    scenario: str
    controller: str             # the run that gave the start state and the starting guess
    window: Window
    ticks: int                  # control ticks in the window
    run_ticks: int              # control ticks in the whole run
    sumsq: Tuple[float, float]              # best input: pitch, yaw [rad^2]
    controller_sumsq: Tuple[float, float]   # the controller's own, same ticks
    shaping_sumsq: Tuple[float, float]      # the shaped reference's own, same ticks
    run_sumsq: float            # the controller over its whole run, both axes
    voltages: np.ndarray        # (2, segments) best main and tail voltages [V]
    series: Dict[str, np.ndarray]   # t, pitch, yaw, raw_pitch, raw_yaw over the window
    starts: List[Tuple[str, float]] = field(default_factory=list)   # (guess, sumsq found)
    evaluations: int = 0
    wall: float = 0.0

    def rmse_floor(self) -> float:
        """Return the run RMSE [rad] of a controller that erred only in the window, at best."""
        return math.sqrt(sum(self.sumsq) / self.run_ticks)

    def rmse_if_best(self) -> float:
        """Return the controller's run RMSE [rad] had it flown the window as the best input."""
        rest = self.run_sumsq - sum(self.controller_sumsq)
        return math.sqrt((rest + sum(self.sumsq)) / self.run_ticks)

    def budget_outside(self, rmse: float) -> float:
        """
        Return the squared error [rad^2] the ticks outside the window may hold.

        That is, for a run RMSE of ``rmse`` [rad] with the window flown as the best input;
        negative if the window alone exceeds it.
        """
        return rmse * rmse * self.run_ticks - sum(self.sumsq)

    def recovery(self, since: float) -> float:
        """Return when [s after ``since``] the best input is back, as ``recovery_time``."""
        return experiments.recovery_time(self.series, since)


def disturbance(sc: Scenario) -> np.ndarray:
    """Return the pitch and yaw disturbance torques (2, K) [N m] of each plant step of ``sc``."""
    n_steps = int(round(sc.duration / sc.plant_dt))
    parts = [d[1:, :, 0] for _, _, d in disturbance_segments(sc, sc.seed, n_steps, n_steps)]
    return np.ascontiguousarray(np.concatenate(parts, axis=1))


def replay(sc: Scenario, kind: str) -> Replay:
    """Run ``sc`` with controller ``kind`` and re-integrate it from its applied voltages."""
    params = scenario_plant(sc)
    every = max(1, int(round(sc.control_period / sc.plant_dt)))
    run = simulate(sc, kind)
    series = run.series
    torques = disturbance(sc)
    n_steps = torques.shape[1]
    voltages = np.ascontiguousarray(np.vstack(
        [np.repeat(series[name], every)[:n_steps] for name in ('u_main', 'u_tail')]))
    states = integrate(np.zeros(N_STATES), voltages, torques, params, sc.plant_dt)
    return Replay(kind, states, voltages, torques, series, every, run.metrics['rmse_raw'])


class _Problem:
    """The window's cost and its gradient, by forward differences from each segment on."""

    def __init__(self, sc: Scenario, rep: Replay, window: Window):
        self.params = scenario_plant(sc)
        self.dt = sc.plant_dt
        self.every = rep.every
        self.seg = max(1, int(round(window.segment / sc.plant_dt)))
        first = int(math.ceil(window.start / sc.control_period - 1e-9))
        last = int(math.floor(window.end / sc.control_period + 1e-9))
        self.segments = (last - first) * self.every // self.seg
        self.a = first * self.every
        self.b = self.a + self.segments * self.seg
        self.x0 = rep.states[:, self.a].copy()
        self.w = np.ascontiguousarray(rep.torques[:, self.a:self.b])
        ticks = slice(first + 1, self.b // self.every + 1)
        self.raw = np.vstack((rep.series['raw_pitch'][ticks], rep.series['raw_yaw'][ticks]))
        self.shaped = np.vstack((rep.series['ref_pitch'][ticks],
                                 rep.series['ref_yaw'][ticks]))
        self.t = rep.series['t'][ticks]
        self.limit = float(sc.u_limit)
        self.evaluations = 0

    def inputs(self, v: np.ndarray) -> np.ndarray:
        return np.repeat(v.reshape(2, self.segments), self.seg, axis=1)

    def errors(self, states: np.ndarray) -> np.ndarray:
        """Return the squared error (2, ticks) of states (7, K + 1) from the window's start."""
        at_ticks = states[:, self.every::self.every]
        return (self.raw - at_ticks[(0, 2), :]) ** 2

    def trajectory(self, v: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        return integrate(self.x0, self.inputs(v), self.w, self.params, self.dt)

    def cost_and_gradient(self, v: np.ndarray):
        states = self.trajectory(v)
        err = self.errors(states).sum(axis=0)
        total = float(err.sum())
        done = np.concatenate(([0.0], np.cumsum(err)))
        u = self.inputs(v)
        grad = np.empty_like(v)
        per_tick = self.seg // self.every
        for axis in range(2):
            for i in range(self.segments):
                k = i * self.seg
                # At the upper limit a step up is cut off by the motor's saturation: step down.
                step = (GRADIENT_STEP if v[axis * self.segments + i] + GRADIENT_STEP
                        <= self.limit else -GRADIENT_STEP)
                du = u[:, k:].copy()
                du[axis, :self.seg] += step
                self.evaluations += 1
                tail = integrate(states[:, k], du, self.w[:, k:], self.params, self.dt)
                # Ticks before segment i are untouched: their cost is the base run's.
                e = (self.raw[:, i * per_tick:] - tail[:, self.every::self.every][(0, 2), :])
                grad[axis * self.segments + i] = (
                    done[i * per_tick] + float(np.sum(e ** 2)) - total) / step
        return total, grad

    def guess(self, voltages: np.ndarray) -> np.ndarray:
        """Return segment means of per-step ``voltages`` (2, K) over the window."""
        part = voltages[:, self.a:self.b].reshape(2, self.segments, self.seg)
        return np.clip(part.mean(axis=2), -self.limit, self.limit).ravel()


def best_inputs(sc: Scenario, window: Window, kind: str = 'afc', max_iterations: int = 500,
                guesses: Optional[Dict[str, Replay]] = None,
                starts: Sequence[str] = ()) -> Best:
    """
    Search the best voltages over ``window`` from the state ``kind``'s run reached there.

    The search starts from the segment means of the voltages of each replayed controller
    named in ``starts`` (all of ``guesses`` if empty; ``guesses`` by default a replay of
    every controller of ``sc``) and keeps the best.
    """
    from scipy.optimize import minimize   # scipy is slow to import; only needed here
    window.validate(sc)
    t0 = time.perf_counter()
    guesses = guesses or {k: replay(sc, k) for k in sc.controllers}
    rep = guesses[kind]
    problem = _Problem(sc, rep, window)
    own = problem.errors(rep.states[:, problem.a:problem.b + 1])
    bounds = [(-problem.limit, problem.limit)] * (2 * problem.segments)
    best_v, best_cost, found_from = None, math.inf, []
    for name in starts or guesses:
        found = minimize(problem.cost_and_gradient, problem.guess(guesses[name].voltages),
                         jac=True, method='L-BFGS-B', bounds=bounds,
                         options={'maxiter': max_iterations})
        found_from.append((name, float(found.fun)))
        if found.fun < best_cost:
            best_v, best_cost = found.x, float(found.fun)
    states = problem.trajectory(best_v)
    sq = problem.errors(states)
    run_ticks = rep.series['t'].size
    at_ticks = states[:, problem.every::problem.every]
    series = {'t': problem.t, 'pitch': at_ticks[0], 'yaw': at_ticks[2],
              'raw_pitch': problem.raw[0], 'raw_yaw': problem.raw[1]}
    return Best(scenario=sc.name, controller=kind, window=window, ticks=problem.t.size,
                run_ticks=run_ticks, sumsq=(float(sq[0].sum()), float(sq[1].sum())),
                controller_sumsq=(float(own[0].sum()), float(own[1].sum())),
                shaping_sumsq=tuple(float(v) for v in
                                    ((problem.raw - problem.shaped) ** 2).sum(axis=1)),
                run_sumsq=rep.rmse_raw ** 2 * run_ticks,
                voltages=best_v.reshape(2, problem.segments),
                series=series, starts=found_from, evaluations=problem.evaluations,
                wall=time.perf_counter() - t0)


def report(best: Best, reference_rmse: Dict[str, float], since: Optional[float],
           goal_ratio: float = 0.7, limit: float = U_LIMIT) -> str:
    """Return the lines ``main`` prints for ``best``; ``reference_rmse`` per controller."""
    w = best.window
    lines = [
        f'{best.scenario}: window {w.start:g} .. {w.end:g} s from the state of the '
        f'{best.controller} run, voltages held {w.segment:g} s; {best.evaluations} runs of '
        f'the window, {best.wall:.0f} s',
        f'  squared raw error summed over the {best.ticks} ticks of the window [rad^2]:',
        f'    {best.controller:4s} pitch {best.controller_sumsq[0]:.2f}, yaw '
        f'{best.controller_sumsq[1]:.2f}, both {sum(best.controller_sumsq):.2f}',
        f'    best pitch {best.sumsq[0]:.2f}, yaw {best.sumsq[1]:.2f}, both '
        f'{sum(best.sumsq):.2f}  (from each guess: '
        + ', '.join(f'{name} {cost:.3f}' for name, cost in best.starts) + ')',
        f'    shaped reference alone (followed exactly) pitch {best.shaping_sumsq[0]:.2f}, '
        f'yaw {best.shaping_sumsq[1]:.2f}, both {sum(best.shaping_sumsq):.2f}',
        f'  best input: pitch {np.min(best.series["pitch"]):+.3f} .. '
        f'{np.max(best.series["pitch"]):+.3f} rad, yaw {np.min(best.series["yaw"]):+.3f} .. '
        f'{np.max(best.series["yaw"]):+.3f} rad; main motor at +/-limit '
        f'{np.mean(best.voltages[0] >= limit - 1e-9):.0%} / '
        f'{np.mean(best.voltages[0] <= -limit + 1e-9):.0%} of the window, tail '
        f'{np.mean(best.voltages[1] >= limit - 1e-9):.0%} / '
        f'{np.mean(best.voltages[1] <= -limit + 1e-9):.0%}',
        f'  run RMSE raw [rad]: {best.controller} '
        f'{math.sqrt(best.run_sumsq / best.run_ticks):.4f}; had it flown the window as the '
        f'best input {best.rmse_if_best():.4f}; any run erring only in the window, at best, '
        f'{best.rmse_floor():.4f}',
    ]
    outside = best.run_ticks - best.ticks
    own_outside = best.run_sumsq - sum(best.controller_sumsq)
    for kind, rmse in reference_rmse.items():
        lines.append(f'    as ratios to the {kind} run ({rmse:.4f}): '
                     f'{best.rmse_if_best() / rmse:.2f} and {best.rmse_floor() / rmse:.2f}')
        budget = best.budget_outside(goal_ratio * rmse)
        room = (f'at most {budget:.1f} rad^2 (RMS {math.sqrt(budget / outside):.4f} rad)'
                if budget >= 0.0 else 'none: the best window alone is above it')
        lines.append(f'    a ratio of {goal_ratio:g} to it leaves the {outside} ticks outside '
                     f'the window {room}; the {best.controller} run has {own_outside:.1f} '
                     f'there (RMS {math.sqrt(own_outside / outside):.4f} rad)')
    if since is not None:
        lines.append(f'  back within 0.05 rad for 2 s after the end of the overload at '
                     f'{since:g} s: best input {best.recovery(since):.2f} s (goal '
                     f'{RECOVERY_GOAL:g} s)')
    return '\n'.join(lines)


def _variant(job):
    """Pool job: the best input of one Monte Carlo variant, from the AFC's state."""
    sc, window, max_iterations = job
    guesses = {k: replay(sc, k) for k in sc.controllers}
    best = best_inputs(sc, window, 'afc', max_iterations, guesses, starts=('afc',))
    since = experiments.overload_end(sc)
    back = (None if since is None
            else experiments.recovery_time(guesses['afc'].series, since))
    after = {k: pitch_after(rep, window.end, sc.u_limit) for k, rep in guesses.items()}
    return best, {k: rep.rmse_raw for k, rep in guesses.items()}, back, after


def pitch_after(rep: Replay, t: float, u_limit: float) -> Tuple[float, float]:
    """
    Return the mean raw pitch error [rad] after ``t`` and the main motor's share at its limit.

    A positive mean with the motor often at ``u_limit`` [V] is a beam left below its
    reference: too little thrust, or a controller that asks too little.
    """
    s = rep.series
    late = s['t'] > t
    return (float(np.mean(s['raw_pitch'][late] - s['pitch'][late])),
            float(np.mean(np.abs(s['u_main'][late]) >= u_limit - 1e-9)))


def variants_report(sc: Scenario, window: Window, count: int, max_iterations: int,
                    workers: int = 2, log=print) -> List[Tuple[Best, Dict[str, float]]]:
    """Run the best input on the first ``count`` Monte Carlo variants of ``sc``; log each."""
    import multiprocessing
    variants = monte_carlo.draw_variants(sc.monte_carlo_variants or count,
                                         sc.monte_carlo_spread, sc.seed)
    count = min(count, len(variants.seeds))
    jobs = [(monte_carlo.variant_scenario(sc, variants, i), window, max_iterations)
            for i in range(count)]
    since = experiments.overload_end(sc)
    log(f'{sc.name}: the first {count} of its {len(variants.seeds)} Monte Carlo variants, '
        f'window {window.start:g} .. {window.end:g} s from the state of the AFC run; run RMSE '
        'raw [rad] (ratios to the PID)')
    out, backs = [], []
    with multiprocessing.get_context('fork').Pool(max(1, workers)) as pool:
        for i, (best, rmse, afc_back, after) in enumerate(pool.imap(_variant, jobs)):
            back = ('' if since is None else f'; back in: afc {afc_back:.2f} s, best input '
                    f'{best.recovery(since):.2f} s')
            back += ('; after the window, mean pitch error / main motor at its limit: ' +
                     ', '.join(f'{k} {m:+.3f} rad / {share:.0%}'
                               for k, (m, share) in after.items()))
            log(f'  variant {i:3d} seed {jobs[i][0].seed}: afc {rmse["afc"]:.4f}, pid '
                f'{rmse["pid"]:.4f} ({rmse["afc"] / rmse["pid"]:.2f}); erring only in the '
                f'window, at best, {best.rmse_floor():.4f} ({best.rmse_floor() / rmse["pid"]:.2f})'
                f'; the afc with the best window {best.rmse_if_best():.4f} '
                f'({best.rmse_if_best() / rmse["pid"]:.2f}){back}')
            out.append((best, rmse))
            backs.append((afc_back, best.recovery(since) if since is not None else None))
    floors = np.array([b.rmse_floor() / r['pid'] for b, r in out])
    if_best = np.array([b.rmse_if_best() / r['pid'] for b, r in out])
    afc = np.array([r['afc'] / r['pid'] for _, r in out])
    log(f'  over the {count}: afc/pid median {np.median(afc):.2f}; best window alone / pid '
        f'median {np.median(floors):.2f} (min {floors.min():.2f}, max {floors.max():.2f}); '
        f'afc with the best window / pid median {np.median(if_best):.2f} '
        f'(min {if_best.min():.2f}, max {if_best.max():.2f})')
    if since is not None:
        log(f'  back within {RECOVERY_GOAL:g} s: afc in '
            f'{sum(a <= RECOVERY_GOAL for a, _ in backs)}, the best input in '
            f'{sum(b <= RECOVERY_GOAL for _, b in backs)} of the {count}')
    return out


def main(argv=None) -> int:
    """Command line: the best input over a window of a paper-suite scenario."""
    names = [sc.name for sc in experiments.paper_suite()]
    ap = argparse.ArgumentParser(
        prog='python -m trms_afc.simulation.oracle',
        description='The lowest raw-reference error any input within the voltage limit '
                    'could reach over a window of a scenario, from the state of a controller run.')
    ap.add_argument('--scenario', required=True, choices=names)
    ap.add_argument('--window', nargs=2, type=float, required=True, metavar=('START', 'END'),
                    help='window [s]; its end must leave room for the recovery hold')
    ap.add_argument('--segment', type=float, default=0.1, help='voltage hold [s]')
    ap.add_argument('--controller', default='afc', choices=('afc', 'pid'),
                    help='whose run gives the state at the start of the window')
    ap.add_argument('--max-iterations', type=int, default=500)
    ap.add_argument('--goal-ratio', type=float, default=0.7,
                    help='RMSE ratio to each controller the budget outside the window is '
                         'given for (issue 11: 0.7)')
    ap.add_argument('--variants', type=int, default=0, metavar='N',
                    help='instead, the first N variants of the Monte Carlo of the scenario, '
                         'each from the state of its AFC run, two at a time')
    args = ap.parse_args(argv)
    sc = next(s for s in experiments.paper_suite() if s.name == args.scenario)
    window = Window(args.window[0], args.window[1], args.segment)
    try:
        window.validate(sc)
        if args.variants < 0:
            raise ValueError(f'--variants must be >= 0, got {args.variants}')
    except ValueError as err:
        ap.error(str(err))
    if args.variants:
        variants_report(sc, window, args.variants, args.max_iterations)
        return 0
    guesses = {k: replay(sc, k) for k in sc.controllers}
    best = best_inputs(sc, window, args.controller, args.max_iterations, guesses)
    rmse = {kind: rep.rmse_raw for kind, rep in guesses.items()}
    print(report(best, rmse, experiments.overload_end(sc), args.goal_ratio, sc.u_limit))
    return 0


if __name__ == '__main__':
    sys.exit(main())
