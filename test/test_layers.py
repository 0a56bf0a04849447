"""
The package's layers: imports only flow down, no cycles, ROS only at the top.

Read from the sources (``ast``), function-local imports included. ``LAYERS`` lists the
subpackages from the bottom up; a module may import from its own layer and those below it.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / 'trms_afc'
LAYERS = ('base', 'physics', 'control', 'simulation', 'rig', 'safety', 'schema', 'ros',
          'nodes', 'tools')
RANK = {name: i for i, name in enumerate(LAYERS)}
# rclpy, the message packages and the bag library belong to the ROS side only.
ROS_ONLY = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs', 'std_srvs',
            'sensor_msgs', 'diagnostic_msgs', 'rosbags', 'ament_index_python')
ROS_LAYERS = ('ros', 'nodes', 'tools')


def modules():
    """Return {dotted module name: path} of every module of the package."""
    found = {}
    for path in PACKAGE.rglob('*.py'):
        parts = path.relative_to(PACKAGE.parent).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        found['.'.join(parts)] = path
    return found


def imports(path: Path):
    """Return the (dotted name, line) of every import in ``path``, local ones too."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.append((node.module, node.lineno))
            # ``from trms_afc.pkg import module`` imports the module itself
            out += [(f'{node.module}.{alias.name}', node.lineno) for alias in node.names]
    return out


def layer(module: str) -> str:
    """Return the layer of a ``trms_afc`` module (its first subpackage)."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def internal_edges():
    """Return {module: {imported trms_afc module: line}} (only names that are modules)."""
    known = modules()
    edges = {}
    for name, path in known.items():
        edges[name] = {}
        for target, line in imports(path):
            if target in known and target != name and layer(target):
                edges[name][target] = line
    return edges


def test_every_module_is_in_a_layer():
    stray = [m for m in modules() if m != 'trms_afc' and layer(m) not in RANK]
    assert not stray, f'modules outside the layers {LAYERS}: {stray}'


def test_imports_only_flow_down():
    wrong = []
    for module, targets in internal_edges().items():
        for target, line in targets.items():
            if RANK[layer(target)] > RANK[layer(module)]:
                wrong.append(f'{module}:{line} imports {target} (layer {layer(target)} is '
                             f'above {layer(module)})')
    assert not wrong, '\n'.join(wrong)


def test_ros_packages_only_in_the_ros_nodes_and_tools_layers():
    wrong = []
    for module, path in modules().items():
        if layer(module) in ROS_LAYERS or module == 'trms_afc':
            continue
        for target, line in imports(path):
            if target.split('.')[0] in ROS_ONLY:
                wrong.append(f'{module}:{line} imports {target}')
    assert not wrong, '\n'.join(wrong)


def test_no_import_cycles():
    edges = internal_edges()
    state = {}
    cycles = []

    def visit(node, stack):
        state[node] = 'open'
        stack.append(node)
        for nxt in edges.get(node, ()):
            if state.get(nxt) == 'open':
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 'done'

    for node in edges:
        if node not in state:
            visit(node, [])
    assert not cycles, '\n'.join(' -> '.join(c) for c in cycles)


def reachable(start: str):
    """Return every ``trms_afc`` module that importing ``start`` can load (local imports too)."""
    edges = internal_edges()
    seen, todo = set(), [start]
    while todo:
        for nxt in edges.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


# What a node must not load: the core it does not run. A reference generator needs no rig
# and no controller, a controller no rig, a driver no controller; none the simulations.
NOT_LOADED = {
    'trms_afc.nodes.reference_generator': ('rig', 'simulation', 'tools', 'control.afc',
                                           'control.pid', 'physics.wind'),
    'trms_afc.nodes.afc_controller': ('rig', 'simulation', 'tools', 'physics.wind'),
    'trms_afc.nodes.trms_driver': ('control', 'simulation', 'tools'),
}


@pytest.mark.parametrize('node', sorted(NOT_LOADED))
def test_a_node_loads_only_the_core_it_runs(node):
    loaded = reachable(node)
    wrong = sorted(m for m in loaded
                   for part in NOT_LOADED[node] if m[len('trms_afc.'):].startswith(part))
    assert not wrong, f'{node} loads {wrong}'


@pytest.mark.parametrize('source, expected', [
    ('import os\nfrom trms_afc.physics import plant\n',
     [('os', 1), ('trms_afc.physics', 2), ('trms_afc.physics.plant', 2)]),
    ('def f():\n    from trms_afc.ros import executor\n',
     [('trms_afc.ros', 2), ('trms_afc.ros.executor', 2)]),
])
def test_the_parser_sees_module_and_local_imports(tmp_path, source, expected):
    path = tmp_path / 'm.py'
    path.write_text(source)
    assert imports(path) == expected
