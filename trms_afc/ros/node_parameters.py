"""
Node parameters from a schema: declared once, with descriptors, checked on every change.

``declare_from_schema`` declares every ``base.fields.ParamSpec`` of a node with a
``ParameterDescriptor`` (description, range, read-only) and installs the node's one
``on_set_parameters`` callback, which refuses a wrong type, an out-of-range value, a bad
choice or a change the core rejects, with the reason in ``SetParametersResult.reason``.
Accepted changes reach the node through its ``on_change`` hook after they are stored.
"""

import re
import sys
from typing import Callable
from typing import Dict
from typing import Mapping
from typing import Sequence

from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from trms_afc.base.fields import coerce
from trms_afc.base.fields import expected
from trms_afc.base.fields import validate

from trms_afc.base.fields import ParamSpec
from trms_afc.schema.common import reject_reason

PARAMETER_TYPES = {
    float: ParameterType.PARAMETER_DOUBLE,
    int: ParameterType.PARAMETER_INTEGER,
    bool: ParameterType.PARAMETER_BOOL,
    str: ParameterType.PARAMETER_STRING,
}


# rclpy's own parameters that would take the node off the steady clock it must run on.
REFUSED_STANDARD = {
    'use_sim_time': (False, 'use_sim_time must stay false: the rig loop, the watchdogs and the '
                            'timers of trms_afc run on the steady clock, and no node here '
                            'publishes /clock'),
}


def standard_reason(name: str, value) -> str:
    """Return why rclpy's standard parameter ``name`` may not take ``value`` ('' if it may)."""
    if name not in REFUSED_STANDARD:
        return ''
    allowed, reason = REFUSED_STANDARD[name]
    if type(value) is type(allowed) and value == allowed:
        return ''
    return f'{reason} (got {value!r})'


class ParameterError(ValueError):
    """A node's parameters (e.g. from a params file) are not acceptable."""


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Build the ROS descriptor of ``spec``: type, description, range, read-only."""
    d = ParameterDescriptor(name=spec.name, type=PARAMETER_TYPES[spec.type],
                            description=spec.description, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(str(c) for c in spec.choices)
    if spec.min is not None and spec.max is not None:
        if spec.type is float:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(spec.min), to_value=float(spec.max), step=0.0)]
        elif spec.type is int:
            d.integer_range = [IntegerRange(
                from_value=int(spec.min), to_value=int(spec.max), step=1)]
    return d


def start_arguments(node_kwargs: Mapping) -> list:
    """Return the arguments a node starts with: the process's, then its own ``cli_args``."""
    return list(sys.argv) + list(node_kwargs.get('cli_args') or ())


def value_source(name: str, argv: Sequence[str]) -> str:
    """Say where a start-up value of parameter ``name`` came from, judged from ``argv``."""
    override = re.compile(rf'(^|:){re.escape(name)}:=')
    files = []
    for i, arg in enumerate(argv):
        following = argv[i + 1] if i + 1 < len(argv) else ''
        if arg in ('-p', '--param') and override.search(following):
            return f'from the command line (-p {following})'
        if arg == '--params-file' and following:
            files.append(following)
    if files:
        return f'from the params file {", ".join(files)}'
    return 'as its default'


def declare_values(node, specs, argv: Sequence[str]) -> Dict[str, object]:
    """
    Declare ``specs`` on ``node`` and return their start-up values, or raise ParameterError.

    Each parameter is first declared loosely (any type, no range, writable), so that rclpy
    does not refuse an override with a traceback before we can say what is wrong; the value
    is coerced as its writer meant (``fields.coerce``) and validated, and only then does the
    parameter get its real descriptor (type, range, read-only).
    """
    values = {}
    for spec in specs:
        loose = ParameterDescriptor(name=spec.name, dynamic_typing=True,
                                    description=spec.description)
        raw = node.declare_parameter(spec.name, spec.default, loose).value
        value = coerce(spec, raw)
        reason = validate(spec, value)
        if reason:
            raise ParameterError(
                f'{node.get_fully_qualified_name()}: parameter {spec.name} = {raw!r} '
                f'{value_source(spec.name, argv)}: expected {expected(spec)} ({reason})')
        if value is not raw:
            node.set_parameters([Parameter(spec.name, value=value)])
        node.set_descriptor(spec.name, descriptor(spec))
        values[spec.name] = value
    return values


def declare_from_schema(node, specs, check: Callable = None,
                        on_change: Callable[[Dict[str, object]], None] = None,
                        argv: Sequence[str] = None) -> Dict[str, object]:
    """
    Declare ``specs`` on ``node``; return ``{name: value}``, kept current on changes.

    ``check(values)`` (one of ``parameters.CHECKS``) raises ValueError for values the core
    refuses. The declared values (defaults, a params file, ``-p`` overrides) are checked
    once at start (``ParameterError``: one line naming the node, the parameter, the value,
    what was expected and where the value came from, ``argv`` by default ``sys.argv``);
    later changes go through the one on-set callback. ``on_change({name: value})`` is
    called after an accepted change is stored.
    """
    argv = sys.argv if argv is None else argv
    for name in REFUSED_STANDARD:
        if node.has_parameter(name):
            reason = standard_reason(name, node.get_parameter(name).value)
            if reason:
                raise ParameterError(f'{node.get_fully_qualified_name()}: parameter {name} '
                                     f'{value_source(name, argv)}: {reason}')
    values = declare_values(node, specs, argv)
    reason = reject_reason(specs, {}, values, check)
    if reason:
        raise ParameterError(f'{node.get_fully_qualified_name()}: {reason}')
    by_name = {s.name: s for s in specs}

    def on_set(params) -> SetParametersResult:
        # Runs before rclpy's own callback (callbacks added later run first), so a refused
        # use_sim_time never reaches the node's clock.
        for p in params:
            reason = standard_reason(p.name, p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        changes = {p.name: p.value for p in params if p.name in by_name}
        for name in changes:
            if by_name[name].read_only:
                return SetParametersResult(successful=False, reason=f'{name} is read-only')
        reason = reject_reason(specs, values, changes, check)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def post_set(params) -> None:
        changes = {p.name: p.value for p in params if p.name in by_name}
        if changes:
            values.update(changes)
            if on_change is not None:
                on_change(changes)

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    return values
