"""The package's layers import only downwards (docs/architecture.md, "Who may import what").

Every module under ``robot_dynamics_ros/`` is parsed with :mod:`ast` (nothing is imported) and
every ``import`` statement is collected, module-level and function-level alike: a lazy import
is still a dependency. The rules:

* ``core`` imports only ``core``; never rclpy nor a ROS interface package (``*_msgs``,
  ``*_srvs``, ``*_interfaces``, ...).
* ``server`` imports only ``core`` and ``server``; never ROS either.
* ``ros`` may import ``core``, ``server`` and ``ros``; ``tools`` may import anything.
* no module outside ``tools`` imports ``tools``.
* Pinocchio is imported only by the core modules that wrap it (:data:`PINOCCHIO_MODULES`);
  every other layer goes through ``RobotDynamics``, and no module outside ``core`` reads the
  Pinocchio model behind it (an attribute named ``model``, as in ``dynamics.model.nq`` or
  ``loaded.model``: ``RobotDynamics`` has ``nq``, ``nv``, ``has_frame``, ``joint_limits``).
* no import cycle between modules.

Known violations of the target design, each removed by the change that fixes it, are listed in
:data:`KNOWN_VIOLATIONS`; :func:`test_known_violations_are_still_real` fails as soon as one of
them is fixed, so the list cannot outlive its reason.
"""

import ast
from dataclasses import dataclass
import json
from pathlib import Path
import subprocess
import sys

import pytest

PACKAGE = 'robot_dynamics_ros'
PACKAGE_DIR = Path(__file__).resolve().parents[1] / PACKAGE

#: Which layers each layer may import (``root`` is ``robot_dynamics_ros/__init__.py``, which
#: every import of the package runs, so it is held to the strictest rule).
ALLOWED_LAYERS = {
    'root': {'root'},
    'core': {'root', 'core'},
    'server': {'root', 'core', 'server'},
    'ros': {'root', 'core', 'server', 'ros'},
    'tools': {'root', 'core', 'server', 'ros', 'tools'},
}
#: Layers that must run without ROS (plain pytest, any Python program).
ROS_FREE_LAYERS = {'root', 'core', 'server'}
#: The only modules that talk to Pinocchio directly: loading the model, the joint-space
#: dynamics, the payload regressor (``pin.bodyRegressor``, identification only) and the
#: moving-base dynamics (the same model under a free-flyer root, ``pin.appendModel``).
PINOCCHIO_MODULES = {
    f'{PACKAGE}.core.model_loading',
    f'{PACKAGE}.core.dynamics',
    f'{PACKAGE}.core.identification',
    f'{PACKAGE}.core.base_motion',
}
ROS_PACKAGES = {'rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'launch', 'launch_ros',
                'ament_index_python', 'rosbag2_py', 'message_filters', 'tf2_ros'}
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')

#: (importing module, imported module or its top-level package) pairs that break a rule of the
#: target design today. Each entry names the change that removes it; the lead deletes the entry
#: at that merge (test_known_violations_are_still_real then insists).
KNOWN_VIOLATIONS = {
}
#: Modules outside core that still read the Pinocchio model (``.model``), with the fix.
KNOWN_MODEL_READERS = {
    # `robot-dynamics info` walks loaded.model (joints, body masses, nq/nv)
    f'{PACKAGE}.tools.cli': 'issue 10 item 4: model facts for `info` from RobotDynamics',
}


@dataclass(frozen=True)
class Import:
    """One import statement: ``target`` is the dotted module name it loads."""

    module: str
    target: str
    line: int


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE_DIR.parent).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


MODULE_PATHS = {_module_name(path): path for path in sorted(PACKAGE_DIR.rglob('*.py'))}


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """Absolute module named by a (possibly relative) ``from ... import``."""
    if node.level == 0:
        return node.module
    base = module.split('.') if is_package else module.split('.')[:-1]
    base = base[:len(base) - (node.level - 1)]
    return '.'.join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[Import]:
    path = MODULE_PATHS[module]
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [Import(module, alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = _resolve(module, path.name == '__init__.py', node)
            if source == '__future__':
                continue
            found.append(Import(module, source, node.lineno))
            # ``from pkg import submodule`` loads the submodule too
            found += [Import(module, f'{source}.{alias.name}', node.lineno)
                      for alias in node.names if f'{source}.{alias.name}' in MODULE_PATHS]
    return found


ALL_IMPORTS = [found for module in MODULE_PATHS for found in _imports(module)]


def _layer(module: str) -> str:
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else 'root'


def _is_internal(target: str) -> bool:
    return target == PACKAGE or target.startswith(PACKAGE + '.')


def _is_ros(target: str) -> bool:
    top = target.split('.')[0]
    return top in ROS_PACKAGES or top.endswith(ROS_SUFFIXES)


def _internal_targets(target: str) -> list[str]:
    """The package modules an import runs: the target and every parent package."""
    parts = target.split('.')
    return [name for name in ('.'.join(parts[:i]) for i in range(1, len(parts) + 1))
            if name in MODULE_PATHS]


def _is_known(found: Import) -> bool:
    top = found.target.split('.')[0]
    return (found.module, found.target) in KNOWN_VIOLATIONS or (
        (found.module, top) in KNOWN_VIOLATIONS)


def _violations(rule) -> list[str]:
    """``module:line imports target`` for every import that ``rule`` refuses, minus known ones."""
    return [f'{found.module}:{found.line} imports {found.target}' for found in ALL_IMPORTS
            if rule(found) and not _is_known(found)]


def test_the_walk_sees_every_layer():
    layers = {_layer(module) for module in MODULE_PATHS}
    assert layers == set(ALLOWED_LAYERS), layers
    assert f'{PACKAGE}.core.dynamics' in MODULE_PATHS
    assert any(found.target == 'pinocchio' for found in ALL_IMPORTS)


def test_each_layer_imports_only_the_layers_below_it():
    def refused(found):
        return _is_internal(found.target) and (
            _layer(found.target) not in ALLOWED_LAYERS[_layer(found.module)])

    assert _violations(refused) == []


def test_core_and_server_never_import_ros():
    def refused(found):
        return _layer(found.module) in ROS_FREE_LAYERS and _is_ros(found.target)

    assert _violations(refused) == []


def test_nothing_outside_tools_imports_tools():
    def refused(found):
        return _layer(found.module) != 'tools' and _layer(found.target) == 'tools' \
            and _is_internal(found.target)

    assert _violations(refused) == []


def test_only_the_wrapping_core_modules_import_pinocchio():
    importers = {found.module for found in ALL_IMPORTS
                 if found.target.split('.')[0] == 'pinocchio'}
    assert importers <= PINOCCHIO_MODULES, sorted(importers - PINOCCHIO_MODULES)


def _model_readers() -> dict[str, list[int]]:
    """Modules outside core with an attribute access named ``model``, and its lines."""
    readers = {}
    for module, path in MODULE_PATHS.items():
        if _layer(module) == 'core':
            continue
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        lines = [node.lineno for node in ast.walk(tree)
                 if isinstance(node, ast.Attribute) and node.attr == 'model']
        if lines:
            readers[module] = sorted(lines)
    return readers


def test_only_the_core_reads_the_pinocchio_model():
    unknown = {module: lines for module, lines in _model_readers().items()
               if module not in KNOWN_MODEL_READERS}
    assert unknown == {}, 'use RobotDynamics (nq, nv, has_frame, joint_limits, ...) instead'


def test_known_model_readers_are_still_real():
    stale = sorted(set(KNOWN_MODEL_READERS) - set(_model_readers()))
    assert stale == [], 'fixed: remove from KNOWN_MODEL_READERS: ' + ', '.join(stale)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(edges.get(node, ())):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return components


def _module_graph() -> dict[str, set[str]]:
    edges = {module: set() for module in MODULE_PATHS}
    for found in ALL_IMPORTS:
        if _is_known(found):
            continue
        for target in _internal_targets(found.target):
            if target != found.module:
                edges[found.module].add(target)
    return edges


def test_no_import_cycles_between_modules():
    assert _cycles(_module_graph()) == []


def test_cycle_finder_finds_a_cycle():
    """The checker itself: a three-module ring and a self-contained pair are reported."""
    ring = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'e'}, 'e': set()}
    assert _cycles(ring) == [['a', 'b', 'c']]


def test_known_violations_are_still_real():
    """Every allow-listed import still exists: once fixed, its entry must go."""
    present = {(found.module, name) for found in ALL_IMPORTS
               for name in (found.target, found.target.split('.')[0])}
    stale = [f'{module} -> {target} ({reason})'
             for (module, target), reason in KNOWN_VIOLATIONS.items()
             if (module, target) not in present]
    assert stale == [], 'fixed: remove from KNOWN_VIOLATIONS: ' + '; '.join(stale)


CORE_MODULES = sorted(module for module in MODULE_PATHS if _layer(module) in {'root', 'core'})


def test_importing_every_core_module_loads_no_ros():
    """A fresh interpreter that imports all of ``core`` has no rclpy or message package loaded."""
    script = (
        'import importlib, json, sys\n'
        f'for name in {CORE_MODULES!r}:\n'
        '    importlib.import_module(name)\n'
        'print(json.dumps(sorted(sys.modules)))\n'
    )
    completed = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                               timeout=60, check=False)
    assert completed.returncode == 0, completed.stderr
    loaded = json.loads(completed.stdout)
    assert f'{PACKAGE}.core.dynamics' in loaded
    assert 'pinocchio' in loaded
    assert [name for name in loaded if _is_ros(name)] == []


@pytest.mark.parametrize('target, expected', [
    ('rclpy.node', True), ('sensor_msgs.msg', True), ('rcl_interfaces.msg', True),
    ('std_srvs.srv', True), ('numpy', False), ('pinocchio', False),
    ('robot_dynamics_ros.ros.messages', False),
])
def test_ros_package_classifier(target, expected):
    assert _is_ros(target) is expected
