"""Plant files: written, read back exactly, refused with the key named, loaded everywhere."""

from dataclasses import asdict
from dataclasses import replace

import pytest
import yaml

from trms_afc.physics import plant_file
from trms_afc.physics.plant import make_params
from trms_afc.physics.plant import PRESETS
from trms_afc.schema import common
from trms_afc.schema import driver_parameters
from trms_afc.simulation.closed_loop import scenario_plant
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.scenario import from_dict
from trms_afc.simulation.scenario import load
from trms_afc.simulation.scenario import ScenarioError


def _rig():
    return make_params('paper', {'T11': 0.8, 'a1': 1.3, 'kc': 1.1}, {'Kcable': 0.012})


def test_a_plant_file_reads_back_the_plant_it_was_written_from(tmp_path):
    path = tmp_path / 'rig.yaml'
    plant_file.write(path, _rig(), 'paper', {'note': 'anything'})
    back = plant_file.read(path)
    assert back == _rig()
    data = yaml.safe_load(path.read_text())
    assert 'u_limit' not in data['parameters'] and data['identification'] == {'note': 'anything'}


def test_the_voltage_limit_stays_with_whoever_loads_the_file(tmp_path):
    path = tmp_path / 'rig.yaml'
    plant_file.write(path, replace(_rig(), u_limit=9.0), 'paper')
    assert plant_file.read(path).u_limit == PRESETS['paper'].u_limit
    sc = Scenario(plant_file=str(path), u_limit=1.5)
    assert scenario_plant(sc).u_limit == 1.5 and scenario_plant(sc).T11 == _rig().T11


@pytest.mark.parametrize('change, words', [
    ({'trms_afc_plant': 2}, 'trms_afc_plant: expected 1'),
    ({'base_preset': 'rig'}, "base_preset: 'rig' unknown"),
    ({'parameters': {'I3': 1.0}}, 'parameters.I3: unknown plant parameter'),
    ({'parameters': {'T11': 'slow'}}, 'parameters.T11: expected a number'),
    ({'parameters': {'T11': True}}, 'parameters.T11: expected a number'),
    ({'parameters': {'end_stops': 1.0}}, 'parameters.end_stops: expected true or false'),
    ({'parameters': {'T11': float('inf')}}, 'parameters.T11: must be finite'),
    ({'parameters': {'T11': 0.0}}, 'T11 must be finite and > 0'),
    ({'extra': 1}, "unknown top-level keys ['extra']"),
])
def test_a_bad_plant_file_is_refused_naming_file_and_key(tmp_path, change, words):
    data = {'trms_afc_plant': 1, 'base_preset': 'paper', 'parameters': {'T11': 1.0}}
    data.update(change)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(plant_file.PlantFileError) as err:
        plant_file.read(path)
    assert str(path) in str(err.value) and words in str(err.value)


def test_a_missing_or_broken_file_is_refused(tmp_path):
    with pytest.raises(plant_file.PlantFileError, match='cannot read the plant file'):
        plant_file.read(tmp_path / 'none.yaml')
    (tmp_path / 'broken.yaml').write_text('parameters: [1, 2')
    with pytest.raises(plant_file.PlantFileError, match='not valid YAML'):
        plant_file.read(tmp_path / 'broken.yaml')


def test_a_scenario_loads_its_plant_file_beside_it_and_fails_early_on_a_bad_one(tmp_path):
    plant_file.write(tmp_path / 'rig.yaml', _rig(), 'paper')
    (tmp_path / 'run.yaml').write_text('name: on_my_rig\nplant: {file: rig.yaml, '
                                       'scale: {Mg: 1.1}}\n')
    sc = load(tmp_path / 'run.yaml')
    assert sc.plant_file == str(tmp_path / 'rig.yaml')
    p = scenario_plant(sc)
    assert p.T11 == _rig().T11 and p.Mg == pytest.approx(_rig().Mg * 1.1)
    with pytest.raises(ScenarioError, match='plant.file: .*cannot read the plant file'):
        from_dict({'name': 'x', 'plant': {'file': str(tmp_path / 'missing.yaml')}}, 'x.yaml')


def test_the_simulated_driver_flies_a_plant_file_and_refuses_a_bad_one(tmp_path):
    values = common.defaults(driver_parameters.DRIVER_PARAMS)
    plant_file.write(tmp_path / 'rig.yaml', _rig(), 'paper')
    values['plant_file'] = str(tmp_path / 'rig.yaml')
    backend = driver_parameters.make_backend('sim', values)
    assert asdict(backend.plant.params) == asdict(replace(_rig(), u_limit=values['u_limit']))
    values['plant_file'] = str(tmp_path / 'missing.yaml')
    with pytest.raises(ValueError, match='missing.yaml: cannot read the plant file'):
        driver_parameters.check_driver(values)
