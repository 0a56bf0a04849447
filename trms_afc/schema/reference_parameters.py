"""
The reference generator's parameters: rate, shaping bandwidth and one reference per axis.

Pure (no rclpy); declared from ``control.reference`` (``Shaping``, ``ReferenceSpec``).
"""

from dataclasses import fields
from typing import Mapping

from trms_afc.base.fields import field_specs
from trms_afc.base.fields import ParamSpec
from trms_afc.control.reference import axis_specs
from trms_afc.control.reference import ReferenceSpec
from trms_afc.control.reference import Shaping
from trms_afc.schema.common import AXES

DEFAULT_REFERENCES = {
    'pitch': ReferenceSpec(kind='step', amplitude=0.2, period=20.0, offset=0.0, start=2.0),
    'yaw': ReferenceSpec(kind='sine', amplitude=0.5, period=20.0, offset=0.0, start=2.0),
}


REFERENCE_PARAMS = (
    ParamSpec('rate_hz', float, 100.0, 1.0, 2000.0, read_only=True,
              description='reference publishing rate [Hz]'),
    ParamSpec('hold_until_restart', bool, False, read_only=True,
              description='hold the reference clock at t = 0 until the first ~/restart '
                          '(trms_bringup sets it: its run starts when the loop has closed)'),
) + field_specs(Shaping, '') + tuple(
    spec for axis in AXES
    for spec in axis_specs(axis, DEFAULT_REFERENCES[axis], axis))


def reference_spec(values: Mapping[str, object], axis: str) -> ReferenceSpec:
    """Build the ``ReferenceSpec`` of ``axis`` from reference generator values."""
    spec = ReferenceSpec(**{f.name: values[f'{axis}.{f.name}'] for f in fields(ReferenceSpec)})
    spec.validate(axis)
    return spec


def check_reference(values: Mapping[str, object]) -> None:
    """Raise ValueError if the core rejects the reference parameter values."""
    for axis in AXES:
        reference_spec(values, axis)
