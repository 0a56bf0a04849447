"""Tests of scripts/compare_results.py: which values count as results."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / 'scripts' / 'compare_results.py'
spec = importlib.util.spec_from_file_location('compare_results', SCRIPT)
compare_results = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_results)

RUN = {'meta': {'command': 'a', 'wall_time_s': 1.0},
       'runs': [{'scenario': 's', 'wall_time_s': 2.0, 'metrics': {'rmse': 0.1}}],
       'table3': [{'ratio': 0.5}]}


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return str(path)


def test_wall_times_and_command_are_not_results(tmp_path, capsys):
    other = json.loads(json.dumps(RUN))
    other['meta'] = {'command': 'b', 'wall_time_s': 9.0}
    other['runs'][0]['wall_time_s'] = 3.0
    assert compare_results.main([_write(tmp_path, 'a.json', RUN),
                                 _write(tmp_path, 'b.json', other)]) == 0
    assert '3 values compared, 0 differ' in capsys.readouterr().out


def test_a_metric_in_the_last_digit_differs(tmp_path, capsys):
    other = json.loads(json.dumps(RUN))
    other['runs'][0]['metrics']['rmse'] = 0.10000000000000002
    other['table3'].append({'ratio': 0.6})
    assert compare_results.main([_write(tmp_path, 'a.json', RUN),
                                 _write(tmp_path, 'b.json', other)]) == 1
    out = capsys.readouterr().out
    assert '/runs[0]/metrics/rmse: 0.1 -> 0.10000000000000002' in out
    assert '/table3[1]/ratio: None -> 0.6' in out
