"""
The parameters of every node, declared once, as data: the three nodes' schemas together.

Pure (no rclpy). Each node's schema lives in its own module (``driver_parameters``,
``controller_parameters``, ``reference_parameters``); ``ros.node_parameters`` declares one
as ROS parameters. Here they are put side by side: ``render_yaml`` writes
``config/trms_afc.yaml`` and ``render_markdown_table`` the README's interface table. Ranges
and descriptions are declared once, on the dataclass fields (``base.fields.ranged``).

Run ``python -m trms_afc.schema.parameters --yaml > config/trms_afc.yaml`` after changing
anything (a test compares the committed file with the rendered schema).
"""

import argparse
import sys

from trms_afc.schema import controller_parameters
from trms_afc.schema import driver_parameters
from trms_afc.schema import interfaces
from trms_afc.schema import reference_parameters

SCHEMAS = {
    interfaces.DRIVER: driver_parameters.DRIVER_PARAMS,
    interfaces.CONTROLLER: controller_parameters.CONTROLLER_PARAMS,
    interfaces.REFERENCE: reference_parameters.REFERENCE_PARAMS,
}
CHECKS = {
    interfaces.DRIVER: driver_parameters.check_driver,
    interfaces.CONTROLLER: controller_parameters.check_controller,
    interfaces.REFERENCE: reference_parameters.check_reference,
}


def format_value(value) -> str:
    """Format a YAML scalar that rcl parses with the right type (floats keep a '.')."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if 'e' in text and '.' not in text:
            mantissa, exponent = text.split('e')
            text = f'{mantissa}.0e{exponent}'
        elif '.' not in text and 'e' not in text:
            text += '.0'
        return text
    return "'" + str(value).replace("'", "''") + "'"


def _nest(specs) -> dict:
    tree = {}
    for s in specs:
        parts = s.name.split('.')
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = s
    return tree


def _render_tree(tree: dict, indent: int, lines: list) -> None:
    pad = ' ' * indent
    for key, item in tree.items():
        if isinstance(item, dict):
            lines.append(f'{pad}{key}:')
            _render_tree(item, indent + 2, lines)
        else:
            note = f'  # {item.range_text}' if item.range_text else ''
            lines.append(f'{pad}{key}: {format_value(item.default)}{note}')


def render_yaml() -> str:
    """
    ``config/trms_afc.yaml``: every parameter of the three nodes with its default.

    Keys are ``/**/<node>`` so the file also applies to nodes in a namespace
    (``-r __ns:=/rig2``); a plain ``<node>:`` key only matches the root namespace.
    """
    lines = ['# Parameters of the trms_afc nodes with their defaults (the schemas in',
             '# trms_afc/schema/). GENERATED: python -m trms_afc.schema.parameters --yaml',
             '# Load with: --ros-args --params-file config/trms_afc.yaml']
    for node, specs in SCHEMAS.items():
        lines.append(f'/**/{node}:')
        lines.append('  ros__parameters:')
        _render_tree(_nest(specs), 4, lines)
    return '\n'.join(lines) + '\n'


TABLE_BEGIN = ('<!-- BEGIN trms_afc interface table '
               '(python -m trms_afc.schema.parameters --markdown) -->')
TABLE_END = '<!-- END trms_afc interface table -->'


def _cell(text) -> str:
    return str(text).replace('|', '\\|')


def render_markdown_table() -> str:
    """One Markdown table of every topic, service and parameter, between the README markers."""
    rows = ['| Node | Kind | Name | Type | Default / QoS | Range | Description |',
            '|---|---|---|---|---|---|---|']
    for node in interfaces.NODE_NAMES:
        for t in interfaces.TOPICS:
            if t.publisher == node:
                qos = interfaces.QOS_DESCRIPTIONS[t.qos]
                rows.append(f'| {node} | publishes | `{t.name}` | {t.msg_type} | {qos} | | '
                            f'{_cell(t.description)} |')
        for t in interfaces.TOPICS:
            if node in t.subscribers:
                rows.append(f'| {node} | subscribes | `{t.name}` | {t.msg_type} | '
                            f'{interfaces.subscription_qos_description(node, t.name)} | | '
                            f'{_cell(t.description)} |')
        for s in interfaces.SERVICES:
            if s.node == node:
                rows.append(f'| {node} | service | `{s.name}` | {s.srv_type} | | | '
                            f'{_cell(s.description)} |')
        for p in SCHEMAS[node]:
            ro = ' (read-only)' if p.read_only else ''
            rows.append(f'| {node} | parameter | `{p.name}` | {p.type.__name__} | '
                        f'`{format_value(p.default)}` | {_cell(p.range_text)} | '
                        f'{_cell(p.description)}{ro} |')
    return '\n'.join([TABLE_BEGIN] + rows + [TABLE_END]) + '\n'


def main(argv=None) -> int:
    """Print the YAML parameter file or the Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--yaml', action='store_true', help='config/trms_afc.yaml')
    group.add_argument('--markdown', action='store_true', help='README interface table')
    args = parser.parse_args(argv)
    sys.stdout.write(render_yaml() if args.yaml else render_markdown_table())
    return 0


if __name__ == '__main__':
    sys.exit(main())
