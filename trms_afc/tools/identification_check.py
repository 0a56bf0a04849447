"""
Identify randomly drawn plants from simulated runs and check the errors (issue 16).

    python -m trms_afc.tools.identification_check --draws 5 [--ros] [--out DIR]

Each draw scales the paper preset's k1, k2, T11, T21, Mg, B1psi, B1phi, kc, a1, b1, a2, b2
by factors uniform in [0.7, 1.3], sets a yaw cable torque Kcable in [0.007, 0.013] N m/rad
and encoder offsets, records 60 s of the identification excitation (PID, multisine on both
axes, rig sensing), identifies the plant from a wrong start (the paper preset times
``--guess-factor``) and compares. Without ``--ros`` the run is ``simulation.closed_loop``
(the driver's plant and encoder model without ROS); with it, ``trms_bringup`` records a bag
from the simulated driver, and ``trms_identify`` reads it.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import yaml

from trms_afc.control import pid
from trms_afc.control.reference import ReferenceSpec
from trms_afc.physics import plant_file
from trms_afc.physics.plant import make_params
from trms_afc.physics.plant import PRESETS
from trms_afc.physics.sensing import SensingParams
from trms_afc.schema.controller_parameters import gain_values
from trms_afc.simulation import identification as ident
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate

DRAWN = ('k1', 'k2', 'T11', 'T21', 'Mg', 'B1psi', 'B1phi', 'kc', 'a1', 'b1', 'a2', 'b2')
# The excitation of the README and of trms_identify's help.
EXCITATION = {'pitch': ReferenceSpec('multisine', 0.25, 30.0, 0.1, 0.0),
              'yaw': ReferenceSpec('multisine', 1.0, 37.5, 0.0, 0.0)}


# The excitation is flown by the shipped PID without its rotor lead (round 12 of
# docs/tuning.md), as the PID flew it before: the lead tracks the multisine so smoothly that
# the tail is at its limit far less of the time (1-20 % of the three ROS draws, against
# 3-49 % without), and the tail's quadratic thrust, the cable and the yaw offset can no
# longer be told apart (through ROS 1 of 3 draws within every tolerance with the lead, 3 of
# 3 without).
def excitation_gains() -> pid.PidGains:
    """Return the PID gains that fly the excitation: the shipped ones, the lead off."""
    return pid.without_lead(pid.default_gains())


def excitation_parameters() -> dict:
    """Return the controller node's parameters that differ for ``excitation_gains``."""
    shipped = gain_values(pid.default_gains(), 'pid')
    return {name: value for name, value in gain_values(excitation_gains(), 'pid').items()
            if value != shipped[name]}


# Tolerances (issue 16): motor lags and the linear thrust per volt (the motor gains as far
# as they can be told from the thrust curve) 5 %; the other parameters 10 %; the pitch
# offset 2 mrad; the yaw offset, seen only through the small cable torque, 20 mrad.
TOLERANCE = {'T11': 0.05, 'T21': 0.05, 'main_lin': 0.05, 'tail_lin': 0.05,
             'main_quad': 0.10, 'tail_quad': 0.10, 'Mg': 0.10, 'B1psi': 0.10, 'B1phi': 0.10,
             'kc': 0.10, 'Kcable': 0.10}
OFFSET_TOLERANCE = {'pitch_offset': 0.002, 'yaw_offset': 0.02}   # [rad]
# The quadratic thrust is the weakest direction of the fit when a motor is mostly at its
# limit (the recording PID's tail is, 56-61 % of the time): through ROS its std was 3.7-7.4 %
# and one CI run missed by 12.8 % (1.7 std). Such a miss is reported as 'uncertain' when
# the fit's own std covers it (within COVER std), not as a wrong model.
WEAK = {'main_quad': 'a1', 'tail_quad': 'a2'}   # quantity: the fitted parameter it scales
COVER = 3.0
HELD_OUT_LIMIT = 2.0    # [% of range]


def draw(seed: int):
    """Return (true plant, encoder offsets [rad]) of draw ``seed``."""
    rng = np.random.default_rng([0x1D, seed])
    scale = {n: float(rng.uniform(0.7, 1.3)) for n in DRAWN}
    truth = make_params('paper', scale, {'Kcable': float(rng.uniform(0.007, 0.013))})
    offsets = (float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.1, 0.1)))
    return truth, offsets


def true_values(truth, offsets, resolution: float):
    """Return the fitted quantities of the true plant, as the fit reports them."""
    out = {n: getattr(truth, n) for n in TOLERANCE if hasattr(truth, n)}
    out.update(ident.thrust_per_volt({}, truth))
    # The encoder truncates toward -inf: on average it reads half a count low.
    out['pitch_offset'] = offsets[0] - resolution / 2
    out['yaw_offset'] = offsets[1] - resolution / 2
    return out


def fitted_values(values):
    """Return the compared quantities of a fit's values."""
    out = {n: values[n] for n in TOLERANCE if n in values}
    out.update(ident.thrust_per_volt(values, PRESETS['paper']))
    out.update({n: values[n] for n in OFFSET_TOLERANCE})
    return out


def errors(true, fitted):
    """Return per quantity (error, tolerance, within): relative, offsets absolute [rad]."""
    out = {}
    for name, tol in TOLERANCE.items():
        err = (fitted[name] - true[name]) / abs(true[name])
        out[name] = (err, tol, abs(err) <= tol)
    for name, tol in OFFSET_TOLERANCE.items():
        err = fitted[name] - true[name]
        out[name] = (err, tol, abs(err) <= tol)
    return out


def record_sim(truth, offsets, seed: int, duration: float = 60.0) -> ident.Record:
    """Record the excitation on ``truth`` with the closed loop (rig sensing), offsets added."""
    sc = Scenario(name='identification', duration=duration, controllers=['pid'],
                  pid_gains=excitation_gains(),
                  reference_pitch=EXCITATION['pitch'], reference_yaw=EXCITATION['yaw'],
                  plant_overrides={n: getattr(truth, n) for n in DRAWN + ('Kcable',)},
                  seed=seed)
    s = simulate(sc, 'pid').series
    return ident.record_from_series({'t': s['t'], 'pitch': s['pitch_meas'] + offsets[0],
                                     'yaw': s['yaw_meas'] + offsets[1],
                                     'applied_main': s['u_main'], 'applied_tail': s['u_tail']})


def bringup_command(plant_path: Path, out: Path, duration: float = 60.0):
    """Return the trms_bringup command that records the excitation on a plant file."""
    cmd = [sys.executable, '-m', 'trms_afc.tools.bringup', '--controller', 'pid', '--no-wind',
           '--duration', str(duration), '--out', str(out), '--quiet',
           '--set', f'trms_driver:plant_file={plant_path}']
    for name, value in excitation_parameters().items():
        cmd += ['--set', f'afc_controller:{name}={value}']
    for axis, spec in EXCITATION.items():
        cmd += [f'--{axis}-kind', spec.kind, f'--{axis}-amplitude', str(spec.amplitude),
                f'--{axis}-period', str(spec.period), f'--{axis}-offset', str(spec.offset),
                f'--{axis}-start', str(spec.start)]
    return cmd


def run_draw(seed: int, ros: bool, out: Path, guess_factor: float) -> dict:
    """Draw, record, identify and compare one plant; return the figures."""
    truth, offsets = draw(seed)
    guess = make_params('paper', {n: guess_factor for n in DRAWN})
    resolution = SensingParams().resolution     # the rig sensing the runs use
    t0 = time.perf_counter()
    if ros:
        offsets = (0.0, 0.0)     # the simulated driver's encoders read the model's angles
        folder = out / f'draw{seed}'
        folder.mkdir(parents=True, exist_ok=True)
        plant_file.write(folder / 'true_plant.yaml', truth, 'paper')
        subprocess.run(bringup_command(folder / 'true_plant.yaml', folder / 'run'),
                       env=dict(os.environ), check=True, timeout=300)
        guess_path = folder / 'guess.yaml'
        plant_file.write(guess_path, guess, 'paper')
        subprocess.run([sys.executable, '-m', 'trms_afc.tools.identify',
                        str(folder / 'run' / 'bag'), '--out', str(folder / 'identified.yaml'),
                        '--guess', str(guess_path), '--quiet'],
                       env=dict(os.environ), check=True, timeout=600)
        report = yaml.safe_load((folder / 'identified.yaml').read_text())
        values = report['identification']['values']
        std = report['identification']['std']
        held_out = report['identification']['test_percent_of_range']
        wall = report['identification']['wall_s']
    else:
        record = record_sim(truth, offsets, seed)
        fit = ident.identify(record, PRESETS['paper'], guess)
        values, held_out, wall = fit.values, fit.test_percent_of_range(), fit.wall_s
        std = fit.std
    errs = errors(true_values(truth, offsets, resolution), fitted_values(values))
    failed = [k for k, v in errs.items() if not v[2]]
    relative_std = {q: std[name] / abs(values[name]) for q, name in WEAK.items()}
    return {'seed': seed, 'ros': ros, 'errors': {k: v[0] for k, v in errs.items()},
            'within': not failed, 'failed': failed, 'relative_std': relative_std,
            'uncertain': [k for k in failed
                          if k in WEAK and abs(errs[k][0]) <= COVER * relative_std[k]],
            'held_out_percent_of_range': held_out, 'identify_s': wall,
            'total_s': time.perf_counter() - t0}


def main(argv=None) -> int:
    """Run the draws; print a table; 0 if every draw is within every tolerance."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--draws', type=int, default=5)
    p.add_argument('--first-seed', type=int, default=1)
    p.add_argument('--ros', action='store_true', help='record through the simulated driver')
    p.add_argument('--guess-factor', type=float, default=1.4,
                   help='start from the paper preset with the drawn parameters times this')
    p.add_argument('--out', type=Path, default=Path('identification_check'))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.draws):
        row = run_draw(seed, args.ros, args.out, args.guess_factor)
        rows.append(row)
        worst = max(row['errors'].items(), key=lambda kv: abs(kv[1]) / (
            TOLERANCE.get(kv[0]) or OFFSET_TOLERANCE[kv[0]]))
        covered = f' ({row["uncertain"]} within {COVER:g} std)' if row['uncertain'] else ''
        print(f'draw {seed}: {"within" if row["within"] else "OUTSIDE"} tolerance '
              f'{row["failed"] or ""}{covered}; worst {worst[0]} {worst[1]:+.4f}; held out pitch '
              f'{row["held_out_percent_of_range"]["pitch"]:.2f} %, yaw '
              f'{row["held_out_percent_of_range"]["yaw"]:.2f} % of range; identify '
              f'{row["identify_s"]:.1f} s', flush=True)
    names = list(TOLERANCE) + list(OFFSET_TOLERANCE)
    print('\n| quantity | tolerance | ' + ' | '.join(f'draw {r["seed"]}' for r in rows) +
          ' | max abs |')
    print('|---|---|' + '---|' * (len(rows) + 1))
    for name in names:
        tol = TOLERANCE.get(name)
        text = f'{100 * tol:.0f} %' if tol else f'{1e3 * OFFSET_TOLERANCE[name]:.0f} mrad'
        vals = [r['errors'][name] for r in rows]
        fmt = (lambda v: f'{100 * v:+.1f} %') if tol else (lambda v: f'{1e3 * v:+.1f} mrad')
        print(f'| {name} | {text} | ' + ' | '.join(fmt(v) for v in vals) +
              f' | {fmt(max(vals, key=abs))} |')
    (args.out / 'report.json').write_text(json.dumps(rows, indent=2))
    ok = all(r['within'] for r in rows) and all(
        max(r['held_out_percent_of_range'].values()) <= HELD_OUT_LIMIT for r in rows)
    print(f'\n{sum(r["within"] for r in rows)} of {len(rows)} draws within every tolerance; '
          f'wrote {args.out / "report.json"}')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
