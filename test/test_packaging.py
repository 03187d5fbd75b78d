"""Packaging: a colcon-style install puts scripts, share files and the ament marker in place."""

from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

from coadapt_ros.resources import share_dir, share_path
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
