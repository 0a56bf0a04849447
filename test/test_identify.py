"""trms_identify end to end: a bag from the simulated driver in, a plant file that flies out."""

import numpy as np
import pytest
import yaml

from trms_afc.physics import plant_file
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.tools import identification_check as check
from trms_afc.tools import identify


def test_bad_input_is_refused_with_a_reason(tmp_path, capsys):
    assert identify.main([str(tmp_path / 'none')]) == 2
    assert 'does not exist' in capsys.readouterr().err
    assert identify.main([str(tmp_path), '--segment', '0']) == 2
    assert '--segment must be > 0' in capsys.readouterr().err
    assert identify.main([str(tmp_path), '--guess', str(tmp_path / 'none.yaml')]) == 2
    assert 'cannot read the plant file' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert identify.main([str(tmp_path / 'empty')]) == 2
    assert 'cannot use' in capsys.readouterr().err


def test_a_bag_of_the_simulated_driver_gives_back_its_plant(ros_env, tmp_path):
    # A plant drawn within +/-30 % (cable torque and motor lags included) flies in the
    # simulated driver for 60 s of the identification excitation; trms_identify reads the
    # bag from a wrong start (1.4 x the paper's values) and must recover it.
    row = check.run_draw(11, ros=True, out=tmp_path, guess_factor=1.4)
    # Every quantity within its tolerance; a quadratic thrust may miss only as far as the
    # fit's own std says it is uncertain (check.WEAK).
    wrong = [k for k in row['failed'] if k not in row['uncertain']]
    assert not wrong, (wrong, row['errors'], row['relative_std'])
    assert max(row['held_out_percent_of_range'].values()) <= check.HELD_OUT_LIMIT
    folder = tmp_path / 'draw11'
    report = yaml.safe_load((folder / 'identified.yaml').read_text())['identification']
    # 6 fitted segments without a gap; a stall of the loaded machine (one CI run at abffa88:
    # 0.10 s in gaps > 80 ms) costs the segments of one warm-up, and they are skipped.
    assert report['segments']['train'] >= 3 and report['segments']['test'] >= 1
    assert (folder / 'identified.png').stat().st_size > 10000
    # The plant file flies: a scenario on it runs, and matches the true plant's run.
    runs = {}
    for name in ('identified', 'true_plant'):
        sc = Scenario(name=name, duration=10.0, plant_file=str(folder / f'{name}.yaml'),
                      reference_pitch=check.EXCITATION['pitch'],
                      reference_yaw=check.EXCITATION['yaw'], seed=5)
        runs[name] = simulate(sc, 'pid', ideal_sensing=True).series
    # Within the held-out tolerance of the identification (% of the excitation's range):
    # a thrust curve accepted as uncertain above may move yaw by more than 0.02 rad (one CI
    # run at 33ccd87, after a fit restarted from the base preset: 0.023 rad of +/-1 rad).
    for axis in ('pitch', 'yaw'):
        gap = np.max(np.abs(runs['identified'][axis] - runs['true_plant'][axis]))
        span = 2.0 * check.EXCITATION[axis].amplitude
        assert gap < check.HELD_OUT_LIMIT / 100.0 * span, (axis, gap)
    assert plant_file.read(folder / 'identified.yaml').T11 == pytest.approx(
        report['values']['T11'])
