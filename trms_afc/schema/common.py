"""
What every node's parameter schema shares: the axes, and reading and checking a schema.

Pure (no rclpy). A schema is a tuple of ``base.fields.ParamSpec``; each node's is in its own
module (``driver_parameters``, ``controller_parameters``, ``reference_parameters``) so a node
loads only the core it runs; ``parameters`` holds all three for the YAML and the README.
"""

from typing import Dict
from typing import Mapping
from typing import Optional

from trms_afc.base.fields import ParamSpec
from trms_afc.base.fields import validate
from trms_afc.schema import interfaces

AXES = interfaces.JOINT_NAMES
CONTROLLERS = ('afc', 'pid')


def defaults(specs) -> Dict[str, object]:
    """Return ``{name: default}`` of a schema."""
    return {s.name: s.default for s in specs}


def find(specs, name: str) -> ParamSpec:
    """Return the spec called ``name`` in ``specs``."""
    for s in specs:
        if s.name == name:
            return s
    raise KeyError(f'no parameter {name!r} in this schema')


def reject_reason(specs, values: Mapping[str, object], changes: Mapping[str, object],
                  check=None) -> Optional[str]:
    """
    Why applying ``changes`` over ``values`` is refused, or None.

    Each change is checked against its spec (unknown names, type, range, choices, read-only
    is up to the caller); then ``check`` (one of CHECKS) builds the core objects from the
    merged values so the core's own validation has the last word.
    """
    by_name = {s.name: s for s in specs}
    for name, value in changes.items():
        if name not in by_name:
            return f'{name} is not a parameter of this node'
        reason = validate(by_name[name], value)
        if reason:
            return reason
    if check is not None:
        try:
            check({**values, **changes})
        except (ValueError, TypeError) as err:
            return str(err)
    return None
