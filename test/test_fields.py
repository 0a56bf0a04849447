"""Tests of trms_afc.base.fields: a field declared once and reused elsewhere."""

from dataclasses import dataclass

import pytest

from trms_afc.base.fields import check
from trms_afc.base.fields import field_specs
from trms_afc.base.fields import ranged
from trms_afc.base.fields import same_as
from trms_afc.control.reference import Shaping
from trms_afc.physics.plant import PlantParams
from trms_afc.physics.plant import SimulatedRig
from trms_afc.simulation.closed_loop import Scenario


@dataclass
class Owner:
    speed: float = ranged(1.5, 0.0, 10.0, 'peak speed [m/s]')


@dataclass
class User:
    speed: float = same_as(Owner, 'speed')


def test_same_as_takes_default_range_and_meaning():
    assert User().speed == 1.5
    assert field_specs(User, '') == field_specs(Owner, '')
    with pytest.raises(ValueError, match='speed = 11.0 is above its maximum 10.0'):
        check(User(speed=11.0))


@pytest.mark.parametrize('owner, name', [(PlantParams, 'u_limit'), (SimulatedRig, 'plant_dt'),
                                         (SimulatedRig, 'seed'), (Shaping, 'prefilter_bandwidth')])
def test_scenario_fields_are_the_ones_the_nodes_declare(owner, name):
    assert field_specs(Scenario, '', (name,)) == field_specs(owner, '', (name,))
