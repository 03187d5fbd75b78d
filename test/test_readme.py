"""The README's Python examples run as written (a user pastes them into a notebook)."""

from pathlib import Path
import re

import pytest

README = Path(__file__).resolve().parents[1] / 'README.md'


def python_blocks():
    """Return the README's ```python blocks, in order."""
    return re.findall(r'^```python\n(.*?)^```$', README.read_text(), re.S | re.M)


def offline_blocks():
    """Return the blocks that need no running node (no rclpy), with an id each."""
    return [pytest.param(block, id=f'block{index}')
            for index, block in enumerate(python_blocks()) if 'import rclpy' not in block]


def write_session_bag(path):
    """Write a small rosbag2 (MCAP) with learning/error values, as bag_recorder names it."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    typestore = get_typestore(Stores.ROS2_JAZZY)
    Float64 = typestore.types['std_msgs/msg/Float64']
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/learning/error', 'std_msgs/msg/Float64',
                                           typestore=typestore)
        for index, value in enumerate((0.05, 0.005, 0.004)):
            writer.write(connection, (index + 1) * 10**9,
                         typestore.serialize_cdr(Float64(data=value), 'std_msgs/msg/Float64'))


def test_the_readme_has_the_examples_it_promises():
    blocks = python_blocks()
    assert any('ArmKinematics' in block and 'import rclpy' not in block for block in blocks)
    assert any('CoactiveLearner' in block for block in blocks)
    assert any('AnyReader' in block for block in blocks)
    assert any('import rclpy' in block for block in blocks)   # checked on running nodes by hand


@pytest.mark.slow
@pytest.mark.parametrize('block', offline_blocks())
def test_readme_python_block_runs_as_written(block, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)   # what the examples write (weights.yaml) stays here
    if 'AnyReader' in block:
        write_session_bag(tmp_path / 'my_session')
    exec(compile(block, str(README), 'exec'), {'__name__': '__readme__'})
    if 'AnyReader' in block:
        out = capsys.readouterr().out
        assert "'/learning/error': 3" in out and '0.004' in out, out
