"""The test harness itself: the test process's DDS profile stays out of the nodes under test."""

import os
from pathlib import Path

from ros_utils import node_env, node_process, TEST_PROFILE

PROFILE = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def test_the_test_process_heartbeats_fast_and_its_nodes_run_on_the_dds_defaults(monkeypatch):
    monkeypatch.setenv(PROFILE, str(TEST_PROFILE))
    assert TEST_PROFILE.is_file()
    assert PROFILE not in node_env()
    assert PROFILE not in node_process('sim_node').env
    monkeypatch.setenv(PROFILE, os.path.relpath(TEST_PROFILE))   # the same file, named so
    assert PROFILE not in node_env()


def test_a_profile_of_the_user_s_own_reaches_the_nodes(monkeypatch, tmp_path):
    own = tmp_path / 'mine.xml'
    own.write_text('<profiles/>')
    monkeypatch.setenv(PROFILE, str(own))
    assert Path(node_env()[PROFILE]) == own
    assert Path(node_process('sim_node').env[PROFILE]) == own


def test_conftest_gives_the_test_process_its_profile_unless_the_user_set_one():
    # conftest sets it with setdefault before any rclpy context exists
    assert os.environ.get(PROFILE) is not None
