"""Packaging checks: package.xml, setup.py/setup.cfg, config files, ROS network pinning."""

from configparser import ConfigParser
import importlib
import importlib.metadata
import importlib.util
from pathlib import Path
import re

from catkin_pkg.package import parse_package
import pytest
import yaml

PKG = 'robot_dynamics_ros'
REPO = Path(__file__).resolve().parents[1]

EXPECTED_EXEC_DEPENDS = {
    'rclpy',
    'sensor_msgs',
    'std_msgs',
    'trajectory_msgs',
    'geometry_msgs',
    'diagnostic_msgs',
    'lifecycle_msgs',
    'rosgraph_msgs',
    'python3-numpy',
    'python3-yaml',
    'pinocchio',
    'example-robot-data',
    'launch',
    'launch_ros',
    'python3-matplotlib',
}
EXPECTED_CONSOLE_SCRIPTS = {
    'robot-dynamics': 'robot_dynamics_ros.tools.entry_points:robot_dynamics',
    'dynamics_node': 'robot_dynamics_ros.tools.entry_points:dynamics_node',
    'sim_node': 'robot_dynamics_ros.tools.entry_points:sim_node',
    'lifecycle_dynamics_node': 'robot_dynamics_ros.tools.entry_points:lifecycle_dynamics_node',
}


@pytest.fixture(scope='module')
def package():
    pkg = parse_package(str(REPO / 'package.xml'))
    pkg.validate()
    return pkg


@pytest.fixture(scope='module')
def distribution():
    """Run setup.py up to (not including) any command and return the Distribution."""
    from distutils.core import run_setup  # setuptools' distutils shim

    mp = pytest.MonkeyPatch()
    mp.chdir(REPO)  # data_files globs are relative to the project root
    try:
        return run_setup(str(REPO / 'setup.py'), stop_after='init')
    finally:
        mp.undo()


def _console_scripts(distribution) -> dict[str, str]:
    scripts = {}
    for line in distribution.entry_points['console_scripts']:
        name, _, target = line.partition('=')
        scripts[name.strip()] = target.strip()
    return scripts


def test_package_xml_validates(package):
    assert package.name == PKG
    assert package.package_format == 3
    assert [str(lic) for lic in package.licenses] == ['Apache-2.0']
    assert package.maintainers and all(m.email for m in package.maintainers)
    assert package.get_build_type() == 'ament_python'


def test_version_matches_setup_py(package, distribution):
    assert re.fullmatch(r'\d+\.\d+\.\d+', package.version)
    assert distribution.get_version() == package.version
    # One literal in setup.py, no computed version.
    text = (REPO / 'setup.py').read_text()
    assert re.findall(r"version='([^']+)'", text) == [package.version]


def test_exec_depends(package):
    assert {dep.name for dep in package.exec_depends} == EXPECTED_EXEC_DEPENDS
    assert {dep.name for dep in package.test_depends} >= {'python3-pytest'}


def test_what_the_launch_files_import_is_an_exec_depend(package):
    """launch/*.launch.py import launch and launch_ros: a rosdep user must get them."""
    import sys

    depends = {dep.name for dep in package.exec_depends}
    for path in sorted((REPO / 'launch').glob('*.launch.py')):
        imported = set(re.findall(r'^(?:from|import) (\w+)', path.read_text(), re.MULTILINE))
        missing = {name for name in imported - set(sys.stdlib_module_names) - {PKG, '__future__'}
                   if name not in depends}
        assert not missing, f'{path.name} imports {missing}, not in package.xml exec_depend'


def test_setup_cfg_installs_scripts_under_lib():
    parser = ConfigParser()
    parser.read(REPO / 'setup.cfg')
    assert parser.get('develop', 'script_dir') == f'$base/lib/{PKG}'
    assert parser.get('install', 'install_scripts') == f'$base/lib/{PKG}'


def test_data_files(distribution):
    data_files = {dest: list(files) for dest, files in distribution.data_files}
    assert data_files['share/ament_index/resource_index/packages'] == [f'resource/{PKG}']
    assert (REPO / 'resource' / PKG).is_file()
    assert data_files[f'share/{PKG}'] == ['package.xml']
    configs = sorted(str(p.relative_to(REPO)) for p in (REPO / 'config').glob('*.yaml'))
    assert data_files[f'share/{PKG}/config'] == configs


def test_console_scripts_declared(distribution):
    assert _console_scripts(distribution) == EXPECTED_CONSOLE_SCRIPTS


@pytest.mark.parametrize('script', sorted(EXPECTED_CONSOLE_SCRIPTS))
def test_entry_point_target_exists(script):
    """Each console script points at an existing module-level callable.

    Fails (does not skip) while the module is still missing.
    """
    module_name, _, func_name = EXPECTED_CONSOLE_SCRIPTS[script].partition(':')
    assert importlib.util.find_spec(module_name) is not None, f'module {module_name} missing'
    module = importlib.import_module(module_name)
    assert callable(getattr(module, func_name, None)), f'{module_name}.{func_name} missing'


def test_console_scripts_on_venv_path(distribution, venv_bin):
    """The pip (venv) install puts every console script into the venv's bin directory."""
    try:
        installed = importlib.metadata.distribution(PKG)
    except importlib.metadata.PackageNotFoundError:
        pytest.fail(f'{PKG} is not installed in this venv: run `make venv`')
    installed_scripts = {
        ep.name: ep.value for ep in installed.entry_points if ep.group == 'console_scripts'
    }
    assert installed_scripts == _console_scripts(distribution), (
        'installed entry points differ from setup.py: run `make venv` to reinstall'
    )
    for name in installed_scripts:
        assert (venv_bin / name).is_file(), f'{venv_bin / name} missing'


def test_config_files_parse():
    configs = sorted((REPO / 'config').glob('*.yaml'))
    assert configs, 'no config/*.yaml'
    node_files = 0
    for path in configs:
        document = yaml.safe_load(path.read_text())
        assert isinstance(document, dict), f'{path.name}: top level must be a mapping'
        node_files += 'robot_dynamics' in document
        for node_name, section in document.items():
            assert isinstance(section, dict) and set(section) == {'ros__parameters'}, (
                f'{path.name}: {node_name}: must hold exactly ros__parameters:'
            )
            assert isinstance(section['ros__parameters'], dict), (
                f'{path.name}: {node_name}.ros__parameters must be a mapping'
            )
    # Params files for the dynamics node (robot_dynamics:), besides e.g. the ros2_control
    # controllers file (controller_manager:): at least Panda and UR5.
    assert node_files >= 2


@pytest.mark.parametrize('path', ['Makefile', '.ci/run'])
def test_ros_network_pinned(path):
    text = (REPO / path).read_text()
    assert re.search(
        r'^\s*export\s+ROS_AUTOMATIC_DISCOVERY_RANGE\s*[:?]?=\s*LOCALHOST\s*$', text, re.M
    ), f'{path} does not export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST'
    assert re.search(r'^\s*export\s+ROS_DOMAIN_ID\b', text, re.M), (
        f'{path} does not export ROS_DOMAIN_ID'
    )
