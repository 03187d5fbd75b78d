"""Scenes: validation, YAML round trips and the two shipped scenarios."""

import numpy as np
import pytest
import yaml

from coadapt_ros.scene import (endpoint_problems, load_scenario, Obstacle, Scene, scenario_path,
                               Table)

SHIPPED = ('leaking_bottle_bowl', 'knife_duck')


def test_obstacle_is_validated_and_immutable():
    center = np.array([0.7, 0.3, -0.05])
    obstacle = Obstacle(center, 0.1, 'bowl')
    center[0] = 5.0
    assert obstacle.center[0] == 0.7  # copied, not aliased
    with pytest.raises(ValueError):
        obstacle.center[0] = 1.0  # read-only
    for bad_radius in (0.0, -0.1, 1.5, float('nan')):
        with pytest.raises(ValueError, match='radius'):
            Obstacle(center, bad_radius, 'bowl')
    with pytest.raises(ValueError, match='NaN'):
        Obstacle([0.7, np.nan, 0.0], 0.1, 'bowl')
    with pytest.raises(ValueError, match='shape'):
        Obstacle([0.7, 0.3], 0.1, 'bowl')
    with pytest.raises(ValueError, match='kind'):
        Obstacle(center, 0.1, '')


def test_table_defaults_are_the_papers():
    table = Table()
    assert table.surface_height == -0.1
    np.testing.assert_array_equal(table.border_points, [[0, 0.8, 0], [0, -0.8, 0]])
    assert table.d_min == 0.1
    with pytest.raises(ValueError, match='d_min'):
        Table(d_min=0.0)
    with pytest.raises(ValueError, match='borders'):
        Table(borders=((0, 0.8, 0),))


def test_scene_kinds_copy_and_round_trip():
    scene = Scene(obstacles=(Obstacle([0.7, 0.3, 0.0], 0.1, 'duck'),
                             Obstacle([0.8, 0.2, 0.0], 0.12, 'bowl'),
                             Obstacle([0.6, 0.1, 0.0], 0.1, 'bowl')), manipulated='knife')
    assert scene.obstacle_kinds() == ('bowl', 'duck')
    assert Scene.from_dict(scene.to_dict()) == scene
    assert Scene.from_dict(yaml.safe_load(yaml.safe_dump(scene.to_dict()))) == scene
    empty = scene.with_obstacles(())
    assert empty.obstacles == () and empty.manipulated == 'knife'
    assert len(scene.obstacles) == 3  # the original is unchanged
    centers, radii = scene.obstacle_arrays()
    assert centers.shape == (3, 3) and radii.tolist() == [0.1, 0.12, 0.1]
    with pytest.raises(ValueError, match='Obstacle'):
        Scene(obstacles=({'kind': 'bowl'},))


def test_from_yaml_reports_bad_files(tmp_path):
    path = tmp_path / 'scene.yaml'
    path.write_text('manipulated: knife\n')
    with pytest.raises(ValueError, match='missing'):
        Scene.from_yaml(path)
    path.write_text('manipulated: knife\nobstacles:\n  - {kind: bowl, center: [0, 0, 0], '
                    'radius: 2.0}\n')
    with pytest.raises(ValueError, match='obstacle 0.*radius'):
        Scene.from_yaml(path)
    path.write_text('manipulated: knife\nobstacles:\n  - {kind: bowl, center: [0, .nan, 0], '
                    'radius: 0.1}\n')
    with pytest.raises(ValueError, match='NaN'):
        Scene.from_yaml(path)
    path.write_text('manipulated: knife\nobstacles: []\ncolour: red\n')
    with pytest.raises(ValueError, match='unknown'):
        Scene.from_yaml(path)
    path.write_text('manipulated: [unclosed\n')
    with pytest.raises(ValueError, match='YAML'):
        Scene.from_yaml(path)
    with pytest.raises(ValueError, match='not found'):
        Scene.from_yaml(tmp_path / 'absent.yaml')
    path.write_text('manipulated: knife\nobstacles:\n  - {kind: duck, center: [0.7, 0.3, 0], '
                    'radius: 0.1}\n')
    assert Scene.from_yaml(path).obstacle_kinds() == ('duck',)


@pytest.mark.parametrize('name', SHIPPED)
def test_shipped_scenarios_load_and_are_table_top_transfers(name, kin):
    scene, start, goal = load_scenario(name)
    assert scene.obstacles and start.shape == (7,) and goal.shape == (7,)
    assert kin.within_limits(start) and kin.within_limits(goal)
    tool_start, tool_goal = kin.fk(start), kin.fk(goal)
    assert 0.6 <= tool_start[0] <= 0.9 and 0.4 <= tool_start[1] <= 0.65
    assert abs(tool_goal[1]) < 0.1
    for tool in (tool_start, tool_goal):
        assert -0.1 < tool[2] < -0.05  # just above the table
        for obstacle in scene.obstacles:
            assert np.linalg.norm(tool - obstacle.center) > obstacle.radius
    assert Scene.from_yaml(scenario_path(name)) == scene
    assert load_scenario(scenario_path(name))[0] == scene


def test_scenario_errors_name_the_problem(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('scene: {manipulated: knife, obstacles: []}\ntask: {start: [0, 0, 0]}\n')
    with pytest.raises(ValueError, match='goal'):
        load_scenario(path)
    path.write_text('scene: {manipulated: knife, obstacles: []}\n'
                    'task: {start: [0, 0, 0], goal: [0, 0, 0, 0, 0, 0, 0]}\n')
    with pytest.raises(ValueError, match='start'):
        load_scenario(path)


def test_obstacle_body_radius_default_validation_and_round_trip():
    from coadapt_ros.scene import DEFAULT_BODY_SHARE

    plain = Obstacle([0.7, 0.3, 0.0], 0.12, 'bowl')
    assert plain.body_radius == pytest.approx(DEFAULT_BODY_SHARE * 0.12)
    sized = Obstacle([0.7, 0.3, 0.0], 0.12, 'bowl', body_radius=0.1)
    assert sized.body_radius == 0.1 and sized != plain
    assert Obstacle.from_dict(sized.to_dict()) == sized
    # a dict without body_radius (today's files) takes the default
    old = {'kind': 'bowl', 'center': [0.7, 0.3, 0.0], 'radius': 0.12}
    assert Obstacle.from_dict(old) == plain
    for bad in (0.0, -0.01, 0.13, float('nan')):
        with pytest.raises(ValueError, match='body_radius'):
            Obstacle([0.7, 0.3, 0.0], 0.12, 'bowl', body_radius=bad)
    scene = Scene(obstacles=(sized, plain))
    assert scene.body_radii().tolist() == [0.1, plain.body_radius]
    assert Scene.from_dict(yaml.safe_load(yaml.safe_dump(scene.to_dict()))) == scene


def test_shipped_scenarios_carry_the_bodies():
    bodies = {'leaking_bottle_bowl': 0.1, 'knife_duck': 0.07}
    for name, body in bodies.items():
        scene, _, _ = load_scenario(name)
        assert [o.body_radius for o in scene.obstacles] == [body]


def test_endpoint_rule_names_each_problem_with_the_adaptation_thresholds():
    table = Table(surface_height=-0.1)
    bowl = Obstacle(center=(0.7, 0.3, -0.05), radius=0.08, kind='bowl')
    ok = {'start': (0.7, 0.5, -0.06), 'goal': (0.7, 0.0, -0.06)}
    assert endpoint_problems(ok, [bowl], table, 1e-3, 0.02) == []
    inside = endpoint_problems({'goal': (0.7, 0.3, -0.05)}, [bowl], table, 1e-3, 0.02)
    assert inside == ['goal puts the tool 80.0 mm inside obstacle 0 (bowl, d_k = 0.080 m)']
    low = endpoint_problems({'start': (0.7, 0.5, -0.09)}, [], table, 1e-3, 0.02)
    assert len(low) == 1 and 'less than the table margin 20.0 mm' in low[0]
    assert endpoint_problems({'start': (0.7, 0.5, -0.09)}, [], table, 1e-3, 0.0) == []
    below = endpoint_problems({'start': (0.7, 0.5, -0.11)}, [], table, 1e-3, 0.02)
    assert len(below) == 1 and '10.0 mm below the table' in below[0]
    # the tolerance: 0.5 mm inside the sphere still counts as outside
    assert endpoint_problems({'s': (0.7, 0.3, -0.05 + 0.0805)}, [bowl], table, 1e-3, 0.0) == []


def test_scene_obstacles_must_be_a_sequence_of_obstacles():
    bowl = Obstacle([0.7, 0.3, -0.05], 0.1, 'bowl')
    for bad in (None, bowl, {'bowl': bowl}, 'bowl', 3):
        with pytest.raises(ValueError, match='obstacles must be a sequence of Obstacle'):
            Scene(obstacles=bad)
    assert Scene(obstacles=[bowl]).obstacles == (bowl,)
    assert Scene(obstacles=(o for o in [bowl])).obstacle_kinds() == ('bowl',)


def test_obstacle_rejects_a_body_outside_the_safety_distance_and_bad_numbers():
    center = np.array([0.7, 0.3, -0.05])
    center.setflags(write=False)
    for body in (0.2, -0.01, 0.0, float('nan')):
        with pytest.raises(ValueError, match='body_radius'):
            Obstacle(center, 0.1, 'bowl', body_radius=body)
    for radius in (np.array([0.1]), None, 'far'):
        with pytest.raises(ValueError, match='obstacle radius must be a number'):
            Obstacle(center, radius, 'bowl')
    with pytest.raises(ValueError, match='obstacle center must be 3 numbers'):
        Obstacle('abc', 0.1, 'bowl')
    assert Obstacle(center, 0.1, 'bowl').center.tolist() == center.tolist()


def test_scenario_files_that_are_not_text_or_not_files_are_named(tmp_path):
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00garbage')
    with pytest.raises(ValueError, match='binary.yaml: not a UTF-8 text file'):
        load_scenario(binary)
    with pytest.raises(ValueError, match='binary.yaml: not a UTF-8 text file'):
        Scene.from_yaml(binary)
    empty = tmp_path / 'empty.yaml'
    empty.write_text('')
    with pytest.raises(ValueError, match='empty.yaml: scenario must be a mapping, got NoneType'):
        load_scenario(empty)
    folder = tmp_path / 'folder.yaml'
    folder.mkdir()
    with pytest.raises(ValueError, match='is a folder'):
        load_scenario(folder)
    with pytest.raises(ValueError, match='is a folder'):
        load_scenario(tmp_path)
    for bad in (None, 3, ''):
        with pytest.raises(ValueError, match='scenario name or a YAML file path'):
            load_scenario(bad)
    with pytest.raises(ValueError, match='not found'):
        load_scenario('no_such_scenario')
