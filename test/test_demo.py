"""`make demo`'s co-active loop end to end (quick form), its shutdown and its pure helpers."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from coadapt_ros.apps import demo
from coadapt_ros.synthetic import scenarios
from coadapt_ros.clients import launch
from coadapt_ros.clients.demo_loop import Stage, StageRow
from coadapt_ros.util.resources import share_path
from coadapt_ros.scene import load_scenario
from coadapt_ros.synthetic.simulated_user import clearance
from ros_utils import node_env


def demo_command(output, *extra):
    """Return the argv of a quick demo run into ``output``."""
    return [launch.executable('coadapt-demo'), '--output', str(output), '--quick', *extra]


def processes_mentioning(text):
    """Return the pids of processes whose command line contains ``text``."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode(
                errors='replace')
        except OSError:
            continue
        if text in cmdline:
            found.append(int(entry.name))
    return found


def wait_until_gone(text, timeout=10.0):
    """Return the pids still mentioning ``text`` after waiting up to ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while processes_mentioning(text) and time.monotonic() < deadline:
        time.sleep(0.2)
    return processes_mentioning(text)


def summary_rows(path):
    """Return the summary table rows as dicts keyed by the header's column names."""
    header, rows = None, []
    for line in Path(path).read_text().splitlines():
        if not line.startswith('| '):
            continue
        cells = [cell.strip() for cell in line.strip().strip('|').split('|')]
        if header is None:
            header = cells
        else:
            assert len(cells) == len(header), line
            rows.append(dict(zip(header, cells)))
    return rows


def assert_png(path, shape=None):
    """Check that ``path`` is a PNG with content (not one flat colour), of ``shape`` if given."""
    import matplotlib.image as mpimg

    image = mpimg.imread(str(path))
    assert image.ndim == 3 and image.shape[2] in (3, 4), (path, image.shape)
    if shape is not None:
        assert image.shape[:2] == shape, (path, image.shape)
    else:
        assert min(image.shape[:2]) >= 200, (path, image.shape)
    assert float(image[..., :3].std()) > 0.01, f'{path} is blank'


def test_quick_demo_runs_the_whole_loop(tmp_path, ros_domain_id):
    output = tmp_path / 'demo'
    params = str(output / 'params')
    result = subprocess.run(demo_command(output), capture_output=True, text=True,
                            timeout=240, stdin=subprocess.DEVNULL, env=node_env())
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert f'ROS_DOMAIN_ID {ros_domain_id}' in result.stdout
    table = summary_rows(output / 'summary.md')
    rows = {(row['scenario'], row['situation'], row['stage']): row for row in table}
    assert [key[2] for key in rows if key[1] == 'training'] == [
        'imitation', 'adapted (initial weights)', 'feedback 1', 'adapted after feedback 1']
    assert [key[2] for key in rows if key[1] == 'new'] == [
        'imitation', 'adapted (learned weights)', 'adapted (initial weights), in-process']
    learned = rows[('leaking_bottle', 'new', 'adapted (learned weights)')]
    assert learned['adaptation'] == 'converged'
    assert learned['manner (wanted)'] == 'around (around: yes)'
    assert learned['sim execution'] != 'not run', learned  # ran, or adaptation_node said why not
    assert float(learned['min clearance (m)']) >= -1e-3
    initial = rows[('leaking_bottle', 'training', 'adapted (initial weights)')]
    # the paper's initial weights go over the bowl
    assert initial['manner (wanted)'] == 'above (around: no)'
    imitation = rows[('leaking_bottle', 'training', 'imitation')]
    assert imitation['manner (wanted)'] == 'through the zone (around: no)'
    assert imitation['sim execution'].startswith('collided'), imitation
    feedback = rows[('leaking_bottle', 'training', 'feedback 1')]
    assert float(feedback['learning error']) > 0.0
    # the product's default rule, said in the summary
    assert 'learning rule checked;' in (output / 'summary.md').read_text()
    # learning changed the weights of the bowl, and the re-adaptation used the new ones
    readapted = rows[('leaking_bottle', 'training', 'adapted after feedback 1')]
    weights = 'obstacle weights [d, dx, dy, dz]'
    assert feedback[weights] != initial[weights]
    assert readapted[weights] == feedback[weights] == learned[weights]
    counts = demo.bag_message_counts(output / 'bag')
    for topic, least in (('/task/request', 2), ('/feedback/trajectory', 1),
                         ('/feedback/accepted', 1), ('/reward/weights', 2),
                         ('/sim/execution', 4), ('/adaptation/trajectory', 3),
                         ('/joint_states', 100)):
        assert counts.get(topic, 0) >= least, (topic, counts)
    store = yaml.safe_load((output / 'weights.yaml').read_text())
    bowl = store['objects']['leaking_bottle']['obstacles']['bowl']
    assert bowl['iterations'] == 1
    assert learned[weights] == '[' + ', '.join(f'{w:g}' for w in np.round(bowl['weights'], 2)) \
        + ']'
    for name in ('imitation', 'adapted_initial', 'learned'):
        assert_png(output / 'snapshots' / f'leaking_bottle_{name}.png', (420, 560))
    for name in ('leaking_bottle_training_paths', 'leaking_bottle_new_joints',
                 'learning_error', 'leaking_bottle_snapshots', 'whole_arm_clearance'):
        assert_png(output / f'{name}.png')
    assert wait_until_gone(params) == []


def test_interrupted_demo_stops_every_node(tmp_path, ros_domain_id):
    output = tmp_path / 'demo'
    params = str(output / 'params')
    # a suite run from a background job (`make test &`, a CI script) inherits SIGINT ignored,
    # and Python then keeps ignoring it: give the demo the default a terminal would
    process = subprocess.Popen(demo_command(output), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL,
                               env=node_env(),
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = []
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'scenario leaking_bottle' in line:
                break
        assert len(processes_mentioning(params)) == len(launch.NODE_ORDER), ''.join(lines)
        process.send_signal(signal.SIGINT)
        rest, _ = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, ''.join(lines) + rest
    assert wait_until_gone(params) == []
    assert (output / 'bag' / 'metadata.yaml').exists()  # the recorder closed its bag


def test_ros_environment_is_loopback_with_a_domain():
    env = launch.ros_environment({'ROS_DOMAIN_ID': '', 'PATH': '/bin'}, default_domain=42)
    assert env['ROS_DOMAIN_ID'] == '42'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['PATH'] == '/bin'
    assert launch.ros_environment({'ROS_DOMAIN_ID': '7'})['ROS_DOMAIN_ID'] == '7'
    try:
        launch.ros_environment({'ROS_DOMAIN_ID': 'seven'})
    except ValueError as error:
        assert 'ROS_DOMAIN_ID' in str(error)
    else:
        raise AssertionError('a bad ROS_DOMAIN_ID was accepted')


def test_worker_nodes_are_given_the_time_their_shutdown_waits(tmp_path):
    # adaptation_node and learning_node join their worker for up to max(30 s, 2 x time_limit):
    # a SIGTERM 10 s after SIGINT (SIGKILL 3 s later) would cut that short
    group = launch.NodeGroup(launch.node_params(tmp_path, time_limit=30.0), tmp_path,
                             launch.ros_environment())
    waits = {name: node.stop_timeout for name, node in group.nodes.items()}
    assert waits['adaptation_node'] >= 60.0, waits   # 2 x its time_limit
    assert waits['learning_node'] >= 60.0, waits     # the same time_limit as adaptation_node
    assert waits['sim_node'] == launch.STOP_WAIT, waits


def test_learning_node_re_adapts_with_adaptation_node_s_settings(tmp_path):
    params = launch.node_params(tmp_path, time_limit=12.0)
    shared = ('time_limit', 'horizon', 'velocity_scale', 'mode')
    defaults = yaml.safe_load(share_path('config', 'adaptation_node.yaml').read_text())
    defaults = defaults['/**']['ros__parameters']
    for name in shared:   # what the demo sets, else the shipped default, is the same for both
        adapting = params['adaptation_node'].get(name, defaults[name])
        assert params['learning_node'].get(name, defaults[name]) == adapting, name
    assert params['learning_node']['time_limit'] == 12.0
    # a worker node whose parameters name no time_limit is given the shipped one's wait
    assert launch.stop_wait('adaptation_node', {}) == launch.stop_wait(
        'adaptation_node', {'time_limit': defaults['time_limit']})


def test_a_slow_but_clean_stop_is_waited_for(tmp_path):
    script = tmp_path / 'slow_node.py'
    script.write_text('import signal, sys, time\n'
                      'signal.signal(signal.SIGINT, lambda *a: (time.sleep(1.0), sys.exit(0)))\n'
                      'print("up", flush=True)\n'
                      'time.sleep(60)\n')
    node = launch.NodeProcess('sim_node', tmp_path / 'params.yaml', env=launch.ros_environment(),
                              log_path=tmp_path / 'slow.log', stop_timeout=30.0)
    node.argv = [sys.executable, str(script)]
    node.start()
    deadline = time.monotonic() + 30.0
    while 'up' not in node.tail() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert node.stop() == 0   # SIGINT, then waited out: not SIGTERM (-15) or SIGKILL (-9)


def test_nodes_started_before_one_that_cannot_start_are_stopped(tmp_path):
    group = launch.NodeGroup({}, tmp_path, launch.ros_environment())
    script = tmp_path / 'idle.py'
    script.write_text('import time\ntime.sleep(60)\n')
    for node in group.nodes.values():
        node.argv = [sys.executable, str(script)]
    group.nodes['imitation_node'].argv = [str(tmp_path / 'missing')]   # Popen: OSError
    with pytest.raises(OSError):
        group.start()
    started = [group.nodes[name] for name in ('bag_recorder', 'sim_node')]
    assert all(node.process is not None and not node.alive for node in started)


def test_node_parameters_keep_the_demo_inside_its_folder(tmp_path):
    params = launch.node_params(tmp_path)
    assert params['adaptation_node']['execute'] is True
    assert Path(params['learning_node']['weights_file']).parent == tmp_path.resolve()
    assert Path(params['bag_recorder']['output']).parent == tmp_path.resolve()
    path = launch.write_params_file(tmp_path / 'sim.yaml', params['sim_node'])
    loaded = yaml.safe_load(path.read_text())
    assert loaded['/**']['ros__parameters']['start_mode'] == 'teleport'


def test_prepare_output_removes_only_what_the_demo_owns(tmp_path):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'metadata.yaml').write_text('x')
    (tmp_path / 'weights.yaml').write_text('x')
    (tmp_path / 'notes.txt').write_text('keep me')
    demo.prepare_output(tmp_path)
    assert not (tmp_path / 'bag').exists() and not (tmp_path / 'weights.yaml').exists()
    assert (tmp_path / 'notes.txt').read_text() == 'keep me'


def test_new_situation_moves_the_ends_and_keeps_the_obstacle_on_the_path(kin):
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    imitation = demo.local_imitation()
    moved, new_start, new_goal = scenarios.new_situation(
        kin, imitation, scene, start, goal, (0.03, 0.04), (-0.03, 0.03), (0.02, -0.02))
    shift = kin.fk(np.array([new_start, new_goal])) - kin.fk(np.array([start, goal]))
    assert np.allclose(shift[:, :2], [[0.03, 0.04], [-0.03, 0.03]], atol=2e-3)
    assert not np.allclose(moved.obstacles[0].center, scene.obstacles[0].center)
    assert clearance(kin.fk(imitation(new_start, new_goal)[0]), moved) < 0.0  # it collides


def test_the_knife_new_situation_keeps_the_duck_beside_the_path(kin):
    scene, start, goal = load_scenario('knife_duck')
    imitation = demo.local_imitation()
    entry, placement = demo.SCENARIOS['knife'], scenarios.SCENARIOS['knife'].placement
    assert placement == 'offset'
    moved, new_start, new_goal = scenarios.new_situation(
        kin, imitation, scene, start, goal, entry['start_shift'], entry['goal_shift'],
        (0.0, 0.0), placement)
    old_tool, tool = kin.fk(imitation(start, goal)[0]), kin.fk(imitation(new_start, new_goal)[0])
    duck, new_duck = scene.obstacles[0], moved.obstacles[0]
    sample = np.argmin(np.linalg.norm(old_tool[:, :2] - duck.center[:2], axis=1))
    np.testing.assert_allclose(new_duck.center[:2] - tool[sample, :2],
                               duck.center[:2] - old_tool[sample, :2], atol=1e-12)
    assert np.linalg.norm(new_duck.center[:2] - tool[sample, :2]) > 0.05  # not re-centred
    assert new_duck.center[2] == duck.center[2]
    shipped = scenarios.new_situation(kin, imitation, scene, start, goal, entry['start_shift'],
                                      entry['goal_shift'], entry['obstacle_shift'], 'offset')
    assert clearance(kin.fk(imitation(*shipped[1:])[0]), shipped[0]) < 0.0  # it collides
    with pytest.raises(ValueError, match='placement'):
        scenarios.new_situation(kin, imitation, scene, start, goal, (0, 0), (0, 0), (0, 0),
                                'bogus')


class _FakeClient:
    """ScenarioRun's client without nodes: every trajectory a line, every run a success."""

    execution_mark = 0

    def __init__(self):
        self.y = None

    def set_scene(self, scene):
        pass

    def park(self, positions):
        pass

    def marks(self):
        return {'sim/execution': 0}

    def request(self, start, goal):
        self.y = start + np.linspace(0.0, 1.0, 50)[:, None] * (goal - start)
        return {'y_D': self.y, 'std': np.full_like(self.y, 0.01), 'stamp': (1, 0),
                'times': np.linspace(0.0, 10.0, 50), 'msg': None}

    def wait_adaptation(self, stamp, marks):
        return {'status': 'converged', 'success': True, 'timings': {'total': 0.1},
                'clearances': {'obstacles': [{'clearance': 0.01}]}}, self.y

    def run_of(self, report, mark, duration):
        return {'status': 'succeeded'}

    def execute(self, msg):
        return 0

    def wait_execution(self, mark, duration):
        return {'status': 'succeeded'}

    def snapshot(self, target):
        return target


class _SatisfiedUser:
    """The simulated user's preferences, but no correction to give."""

    def __init__(self):
        from coadapt_ros.synthetic.simulated_user import SimulatedUser
        self.context = SimulatedUser().context

    def feedback(self, *args, **kwargs):
        from types import SimpleNamespace
        return SimpleNamespace(trajectory=None, blend=None)


def test_the_learned_row_shows_the_learned_weights_when_the_user_is_satisfied(tmp_path, kin):
    # a user satisfied at a feedback round keeps the loop's weight table: the new situation's
    # row shows the weights it was adapted with, not the initial ones
    from coadapt_ros.clients.demo_loop import ScenarioRun
    from coadapt_ros.learning import WeightStore

    scene, start, goal = load_scenario('leaking_bottle_bowl')
    table = WeightStore(tmp_path / 'weights.yaml').table()
    table['objects'] = {'leaking_bottle': {
        'iterations': 1, 'w_D': [30.0] * 7, 'w_C': 10.0, 'w_B': 0.0, 'w_S': 0.0,
        'obstacles': {'bowl': {'iterations': 1, 'weights': [0.0, -20.0, 0.5, -9.0]}}}}
    spec = {'name': 'leaking_bottle', 'title': 'bottle', 'training': (scene, start, goal),
            'new': (scene, start, goal)}
    run = ScenarioRun(_FakeClient(), _SatisfiedUser(), kin, spec, tmp_path, 10.0,
                      progress=lambda line: None)
    rows = run.run(feedbacks=3, weights_table=table)
    (learned,) = [row for row in rows if row.stage == Stage.LEARNED]
    np.testing.assert_allclose(learned.weights, [0.0, -20.0, 0.5, -9.0])


def test_the_nodes_are_stopped_even_if_the_client_fails_to_close(tmp_path):
    from coadapt_ros.clients.demo_loop import Loop

    class Broken:
        def close(self):
            raise RuntimeError('context already shut down')
    loop = Loop(tmp_path, launch.node_params(tmp_path), launch.ros_environment())
    stopped = []
    loop.group.stop = lambda: stopped.append(True) or {'sim_node': 0}
    loop.client = Broken()
    with pytest.raises(RuntimeError, match='already shut down'):
        loop.close()
    assert stopped == [True] and loop.client is None   # the nodes were stopped all the same


def test_summary_has_one_row_per_stage_and_marks_the_manner(tmp_path):
    around = scenarios.MannerJudgement('around', around=True, above=False, clearance=0.02)
    through = scenarios.MannerJudgement('around', around=True, above=False, clearance=-0.03)
    y = np.zeros((5, 7))
    rows = [StageRow('s', 'new', Stage.LEARNED, y, around, 0.004, status='converged',
                     solve_time=0.5, clearance=0.01, sim='succeeded',
                     weights=np.array([0, -20, 1, -14])),
            StageRow('s', 'training', Stage.IMITATION, y, through, -0.05, sim='collided'),
            StageRow('s', 'training', Stage.READAPTED, y, around, 0.01, iteration=2)]
    path = tmp_path / 'summary.md'
    path.write_text(demo.summary_markdown(rows, ['a note']))
    table = summary_rows(path)
    assert [row['stage'] for row in table] == ['adapted (learned weights)', 'imitation',
                                               'adapted after feedback 2']
    assert table[0]['manner (wanted)'] == 'around (around: yes)'
    assert table[0]['obstacle weights [d, dx, dy, dz]'] == '[0, -20, 1, -14]'
    assert table[0]['min clearance (m)'] == '0.0100'  # the adaptation's report first
    assert table[0]['solve time (s)'] == '0.50' and table[0]['link clearance (m)'] == '0.0040'
    # through a safety sphere counts as no manner, whatever the path does beside it
    assert table[1]['manner (wanted)'] == 'through the zone (around: no)'
    assert table[1]['min clearance (m)'] == '-0.0300' and table[1]['adaptation'] == '-'
    assert table[2]['sim execution'] == 'not run' and table[2]['learning error'] == '-'
    assert path.read_text().rstrip().endswith('a note')


def test_a_node_that_cannot_start_fails_the_demo_clearly(tmp_path, ros_domain_id):
    output = tmp_path / 'demo'
    result = subprocess.run(demo_command(output, '--set', 'sim_node.start_mode=bogus'),
                            capture_output=True, text=True, timeout=120,
                            stdin=subprocess.DEVNULL, env=node_env())
    assert result.returncode == 1, result.stdout[-2000:] + result.stderr[-2000:]
    assert 'FAILED: sim_node exited with status 2' in result.stderr
    assert 'start_mode' in result.stderr  # the node's own reason, from its log
    assert wait_until_gone(str(output / 'params')) == []


def test_overrides_are_parsed_as_yaml_and_checked():
    assert demo.parse_overrides(['sim_node.gui=true', 'adaptation_node.horizon=7']) == {
        'sim_node': {'gui': True}, 'adaptation_node': {'horizon': 7}}
    for bad in ('sim_node.gui', 'nobody.x=1', 'sim_node=1'):
        try:
            demo.parse_overrides([bad])
        except ValueError as error:
            assert '--set' in str(error)
        else:
            raise AssertionError(f'{bad!r} was accepted')
