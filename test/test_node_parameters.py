"""
Tests of trms_afc.ros.node_parameters: start-up values, their errors, where they came from.

A bad parameter from the command line or a params file must end a node with one line on
stderr naming the node, the parameter, the value, what was expected and where it came from,
and a nonzero exit status; an int for a float parameter is that float, a whole float for an
int parameter that int. Every case runs against all three nodes as processes.
"""

import os
import subprocess
import sys

from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
import pytest

from trms_afc.nodes.afc_controller import AfcController
from trms_afc.nodes.reference_generator import ReferenceGenerator
from trms_afc.nodes.trms_driver import TrmsDriver
from trms_afc.ros.node_parameters import ParameterError
from trms_afc.ros.node_parameters import value_source

NODES = {'trms_driver': TrmsDriver, 'afc_controller': AfcController,
         'reference_generator': ReferenceGenerator}
# One float parameter of each node with a range, and what is out of it.
FLOAT = {'trms_driver': ('rate_hz', '1000', '5.0'),
         'afc_controller': ('afc.pitch.gamma', '20', '-5.0'),
         'reference_generator': ('rate_hz', '100', '0.0')}


def test_value_source_names_the_command_line_the_params_file_or_the_default():
    argv = ['x', '--ros-args', '--params-file', 'a.yaml', '-p', 'rate_hz:=10']
    assert value_source('rate_hz', argv) == 'from the command line (-p rate_hz:=10)'
    assert value_source('slew_rate', argv) == 'from the params file a.yaml'
    assert value_source('afc.pitch.gamma', ['x', '-p', 'trms:afc.pitch.gamma:=1.0']) == (
        'from the command line (-p trms:afc.pitch.gamma:=1.0)')
    assert value_source('gamma', ['x', '-p', 'afc.pitch.gamma:=1.0']) == 'as its default'


def run_node(name: str, ros_args, ros_env) -> subprocess.CompletedProcess:
    """Start node ``name`` as a process with ``ros_args``; return how it ended."""
    return subprocess.run([sys.executable, '-m', f'trms_afc.nodes.{name}', '--ros-args']
                          + list(ros_args), env=dict(os.environ), capture_output=True,
                          text=True, timeout=60)


def one_line_error(done: subprocess.CompletedProcess) -> str:
    """Return the single stderr line of a node that refused to start."""
    assert done.returncode != 0, done.stderr
    assert 'Traceback' not in done.stderr, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    return lines[0]


@pytest.mark.parametrize('name', sorted(NODES))
def test_a_wrong_type_on_the_command_line_is_one_line(name, ros_env):
    param = FLOAT[name][0]
    line = one_line_error(run_node(name, ['-p', f'{param}:=fast'], ros_env))
    assert line == (f"error: /{name}: parameter {param} = 'fast' from the command line "
                    f'(-p {param}:=fast): expected a float in '
                    f"{_range(name, param)} ({param} must be of type float, got str 'fast')")


@pytest.mark.parametrize('name', sorted(NODES))
def test_a_wrong_type_in_a_params_file_is_one_line(name, ros_env, tmp_path):
    param = FLOAT[name][0]
    path = tmp_path / 'bad.yaml'
    path.write_text(f"/**:\n  ros__parameters:\n    {param}: 'fast'\n")
    line = one_line_error(run_node(name, ['--params-file', str(path)], ros_env))
    assert line.startswith(f"error: /{name}: parameter {param} = 'fast' from the params file "
                           f'{path}: expected a float in')


@pytest.mark.parametrize('name', sorted(NODES))
def test_a_value_out_of_range_is_one_line(name, ros_env):
    param, _, bad = FLOAT[name]
    line = one_line_error(run_node(name, ['-p', f'{param}:={bad}'], ros_env))
    assert line.startswith(f'error: /{name}: parameter {param} = {bad} from the command line')
    assert 'below its minimum' in line


def _range(name: str, param: str) -> str:
    from trms_afc.schema import parameters
    specs = parameters.SCHEMAS[name]
    return next(s for s in specs if s.name == param).range_text


@pytest.mark.parametrize('name', sorted(NODES))
def test_an_int_for_a_float_parameter_is_that_float(name, ros_context):
    param, whole, _ = FLOAT[name]
    node = NODES[name](context=ros_context, cli_args=['--ros-args', '-p', f'{param}:={whole}'])
    try:
        assert node.params[param] == float(whole) and type(node.params[param]) is float
        got = node.get_parameter(param)
        assert got.type_ == Parameter.Type.DOUBLE and got.value == float(whole)
        assert node.describe_parameter(param).type == ParameterType.PARAMETER_DOUBLE
        # The real descriptor is in place after start: a string is refused as before.
        result = node.set_parameters([Parameter(param, value='fast')])[0]
        assert not result.successful and node.get_parameter(param).value == float(whole)
    finally:
        node.destroy_node()


def test_a_whole_float_for_an_int_parameter_is_that_int_and_a_fraction_is_refused(
        ros_context):
    node = TrmsDriver(context=ros_context,
                      cli_args=['--ros-args', '-p', 'sensing.counts_per_rev:=2048.0'])
    try:
        assert node.params['sensing.counts_per_rev'] == 2048
        assert type(node.params['sensing.counts_per_rev']) is int
        assert node.describe_parameter('backend').read_only, 'read-only stays read-only'
    finally:
        node.destroy_node()
    with pytest.raises(ParameterError, match=r'sensing.counts_per_rev = 2048.5 from the '
                                             r'command line .*expected an int in'):
        TrmsDriver(context=ros_context,
                   cli_args=['--ros-args', '-p', 'sensing.counts_per_rev:=2048.5'])


@pytest.mark.parametrize('name', sorted(NODES))
def test_use_sim_time_is_refused_live_and_at_start(name, ros_context):
    node = NODES[name](context=ros_context)
    try:
        for value in (True, 'yes', 1):
            result = node.set_parameters([Parameter('use_sim_time', value=value)])[0]
            assert not result.successful and result.reason, value
        assert node.get_parameter('use_sim_time').value is False
        assert not node.get_clock().ros_time_is_active, 'the clock never switched'
        assert 'steady clock' in node.set_parameters(
            [Parameter('use_sim_time', value=True)])[0].reason
        assert node.set_parameters([Parameter('use_sim_time', value=False)])[0].successful
    finally:
        node.destroy_node()
    with pytest.raises(ParameterError, match=r'use_sim_time from the command line .*steady'):
        NODES[name](context=ros_context, cli_args=['--ros-args', '-p', 'use_sim_time:=true'])
