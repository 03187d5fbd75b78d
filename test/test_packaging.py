"""Packaging: a colcon-style install puts scripts, share files and the ament marker in place."""

from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

from coadapt_ros.util.resources import share_dir, share_path
import pytest

ROOT = Path(__file__).resolve().parent.parent
NODES = ['sim_node', 'imitation_node', 'adaptation_node', 'feedback_node', 'learning_node',
         'bag_recorder']


def test_package_xml_is_format_3_ament_python():
    root = ElementTree.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'coadapt_ros'
    assert root.find('export').findtext('build_type') == 'ament_python'
    depends = {e.text for e in root if e.tag.endswith('depend')}
    for dep in ['rclpy', 'std_msgs', 'std_srvs', 'sensor_msgs', 'geometry_msgs',
                'trajectory_msgs', 'visualization_msgs', 'python3-numpy', 'python3-scipy']:
        assert dep in depends


def test_share_dir_finds_config_and_urdf():
    assert (share_dir() / 'config').is_dir()
    assert share_path('urdf', 'baxter_left_arm.urdf').is_file()
    assert share_path('urdf', 'table.urdf').is_file()


@pytest.mark.slow
def test_colcon_style_install_layout(tmp_path):
    """Run what colcon's ament_python build runs: setup.py install into a prefix."""
    prefix = tmp_path / 'install'
    subprocess.run(
        [sys.executable, 'setup.py', '-q', 'build', '--build-base', str(tmp_path / 'build'),
         'egg_info', '--egg-base', str(tmp_path),
         'install', '--prefix', str(prefix), '--record', str(tmp_path / 'record.txt'),
         '--single-version-externally-managed'],
        cwd=ROOT, check=True, capture_output=True)
    for node in NODES + ['coadapt-demo']:
        assert (prefix / 'lib' / 'coadapt_ros' / node).is_file(), node  # `ros2 run` finds it
    share = prefix / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'coadapt_ros').is_file()
    assert (share / 'coadapt_ros' / 'package.xml').is_file()
    assert (share / 'coadapt_ros' / 'urdf' / 'baxter_left_arm.urdf').is_file()
    assert list((share / 'coadapt_ros' / 'config').glob('*.yaml'))
    assert (share / 'coadapt_ros' / 'config' / 'scenarios' / 'knife_duck.yaml').is_file()
    assert len(list((share / 'coadapt_ros' / 'data' / 'demonstrations').iterdir())) >= 20


@pytest.mark.slow
def test_colcon_build(tmp_path):
    """`colcon build` of a copy of the package gives what `ros2 run coadapt_ros <node>` needs."""
    import shutil

    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.fail('colcon is not installed in the venv (requirements.txt lists it)')
    src = tmp_path / 'ws' / 'src' / 'coadapt_ros'
    ignore = shutil.ignore_patterns('.venv', '.git', 'out', 'build', 'install', 'log',
                                    '__pycache__', '*.egg-info')
    shutil.copytree(ROOT, src, ignore=ignore)
    result = subprocess.run([str(colcon), 'build', '--packages-select', 'coadapt_ros'],
                            cwd=tmp_path / 'ws', capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    install = tmp_path / 'ws' / 'install' / 'coadapt_ros'
    for node in NODES:
        assert (install / 'lib' / 'coadapt_ros' / node).is_file(), node
    assert (install / 'share' / 'coadapt_ros' / 'package.xml').is_file()
    assert (install / 'share' / 'coadapt_ros' / 'urdf' / 'table.urdf').is_file()


# --------------------------------------------------------------------------------------------
# rosdep: every key resolves for Jazzy, every import is declared
# --------------------------------------------------------------------------------------------

#: Keys that resolve for Jazzy: a copy of ros/rosdistro's rosdep/base.yaml, rosdep/python.yaml
#: and jazzy/distribution.yaml package names (/work/shared/ros/rosdep-keys.txt).
ROSDEP_KEYS = ROOT / 'test' / 'data' / 'rosdep-keys.txt'
#: Third-party Python modules the code imports -> their rosdep key (None: no key; installed
#: with pip, as the README says).
PYTHON_KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'pybullet': 'python3-pybullet-pip',
    'yourdfpy': 'python3-yourdfpy-pip', 'rosbags': 'python3-rosbags-pip',
    'pytest': 'python3-pytest', 'setuptools': 'python3-setuptools',
    'colcon_core': 'python3-colcon-common-extensions',
    'colcon_python_setup_py': 'python3-colcon-common-extensions',
    'osqp': None, 'threadpoolctl': None, 'mcap': None, 'clarabel': None, 'daqp': None,
}
#: Modules of this repository (the package and the test and bench helpers).
FIRST_PARTY = {'coadapt_ros', 'ros_utils', 'node_fixtures', 'conftest', '_timing'}
# test modules reuse each other's helpers (test_bad_inputs imports the node tests' clients)
FIRST_PARTY |= {path.stem for path in Path(__file__).parent.glob('test_*.py')}
# and benches each other's scenes (bench_adaptation_steps solves bench_adaptation's)
FIRST_PARTY |= {path.stem for path in (Path(__file__).parents[1] / 'bench').glob('bench_*.py')}


def _keys():
    return {line.strip() for line in ROSDEP_KEYS.read_text().splitlines()
            if line.strip() and not line.startswith('#')}


def _depends():
    """Return {tag: set of keys} of package.xml (depend, exec_depend, test_depend, ...)."""
    found = {}
    for element in ElementTree.parse(ROOT / 'package.xml').getroot():
        if isinstance(element.tag, str) and element.tag.endswith('depend'):
            found.setdefault(element.tag, set()).add(element.text.strip())
    return found


def _imports(folder):
    """Return the top-level module names imported by the .py files under ``folder``."""
    import ast

    names = set()
    for path in sorted((ROOT / folder).rglob('*.py')) if (ROOT / folder).is_dir() else [
            ROOT / folder]:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split('.')[0])
    return names


def test_the_rosdep_key_list_is_the_full_jazzy_list():
    keys = _keys()
    assert len(keys) > 4000
    assert {'rclpy', 'std_msgs', 'python3-numpy', 'python3-pybullet-pip'} <= keys
    assert 'python3-osqp-pip' not in keys   # the key the README once used: it does not exist


def test_every_package_xml_key_resolves_for_jazzy():
    keys = _keys()
    declared = set().union(*_depends().values())
    unknown = sorted(declared - keys)
    assert not unknown, f'package.xml keys rosdep cannot resolve for Jazzy: {unknown}'


def test_every_import_is_declared_in_package_xml_or_installed_with_pip():
    keys, depends = _keys(), _depends()
    run = depends.get('depend', set()) | depends.get('exec_depend', set())
    test = run | depends.get('test_depend', set())
    stdlib = set(sys.stdlib_module_names)
    readme = (ROOT / 'README.md').read_text()
    requirements = (ROOT / 'requirements.txt').read_text()
    for folder, declared in (('coadapt_ros', run), ('test', test), ('bench', test),
                             ('tools', test), ('setup.py', test)):
        for name in sorted(_imports(folder) - stdlib - FIRST_PARTY):
            if name not in PYTHON_KEYS:  # a ROS package: declared under its own name
                assert name in keys, (f'{folder} imports {name}: add its rosdep key (or None '
                                      'and a pip line in the README) to PYTHON_KEYS')
                assert name in declared, f'{folder} imports {name}: declare it in package.xml'
                continue
            key = PYTHON_KEYS[name]
            if key is None:
                assert 'pip install' in readme and name in readme.split('## Building')[1], \
                    f'the README must say that {name} is installed with pip'
                assert name in requirements, f'requirements.txt must list {name}'
            else:
                assert key in keys and key in declared, f'{folder} imports {name}: declare {key}'


# --------------------------------------------------------------------------------------------
# colcon test: the tests and coadapt-demo find the nodes in lib/coadapt_ros
# --------------------------------------------------------------------------------------------

def test_setup_py_declares_pytest_so_colcon_test_runs_the_suite():
    """Declare pytest: colcon runs pytest only then (else unittest, which finds 0 tests)."""
    from colcon_core.package_augmentation.python import extract_dependencies
    from colcon_python_setup_py.package_identification.python_setup_py import (
        get_setup_information)

    tests = extract_dependencies(get_setup_information(ROOT / 'setup.py')).get('test', ())
    assert 'pytest' in {str(d) for d in tests}


def test_executables_are_found_in_lib_coadapt_ros_of_a_sourced_workspace(
        tmp_path, monkeypatch):
    from coadapt_ros.clients import launch

    prefix = tmp_path / 'install' / 'coadapt_ros'
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'coadapt_ros'
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    script = prefix / 'lib' / 'coadapt_ros' / 'only_in_the_install'
    script.parent.mkdir(parents=True)
    script.write_text('#!/bin/sh\n')
    script.chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', '/nowhere')
    assert launch.executable('only_in_the_install') == str(script)
    with pytest.raises(launch.DemoError, match='lib/coadapt_ros'):
        launch.executable('no_such_node')
    # without the workspace: next to this Python, as in a venv
    monkeypatch.delenv('AMENT_PREFIX_PATH')
    here = Path(sys.executable).parent
    if (here / 'sim_node').is_file():
        assert launch.executable('sim_node') == str(here / 'sim_node')
