"""Benchmark: how closely the PyBullet stand-in follows the arm commands of a demo run.

Run: ``.venv/bin/python bench/bench_sim_tracking.py [out/demo/bag]`` after ``make demo``.
Replays every ``arm/joint_trajectory`` of the bag in :class:`ArmSimulator`, in the scene of its
time, as sim_node executes it at the demo's 5x real time (20 physics steps of 1/400 s per
control period), with sim_node's command (the plan at each physics step's start with the step's
mean velocity, motors ``FORCE_SCALE`` x the URDF effort limits) and, for comparison, with a
naive one (the plan at the step's end with its slope, the URDF effort limits). Prints a
markdown table per command: the largest joint error over the physics steps, the tool point's
and the collision spheres' largest deviation from where the plan puts them, the smallest
distance of the arm's URDF geometry to an object's body as executed and as planned (the same
plan, set kinematically), the final joint error and the largest motor torque over the effort
limits. No node is started and nothing is published.
"""

import argparse
from pathlib import Path
import sys
import time

from coadapt_ros.kinematics import ArmKinematics, BAXTER_LEFT_JOINTS
from coadapt_ros.nodes.pybullet_sim import ArmSimulator, TrajectoryPlan
from coadapt_ros.nodes.sim_node import FORCE_SCALE
from coadapt_ros.util.resources import share_path
from coadapt_ros.scene import Obstacle
import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores

NAMES = list(BAXTER_LEFT_JOINTS)
#: sim_node in the demo: 100 Hz control at real_time_factor 5, physics at 400 Hz.
PERIOD, SUBSTEPS, SETTLE = 0.05, 20, 0.3
TOPICS = ('/arm/joint_trajectory', '/scene/obstacles')


def _seconds(duration):
    return duration.sec + 1e-9 * duration.nanosec


def read_bag(path):
    """Return the bag's arm commands, each ``(times (N,), positions (N, 7), obstacles)``.

    ``obstacles`` maps ``(ns, id)`` to the Obstacle of the latest scene before the command.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    scene, commands = {}, []
    with Reader(path) as reader:
        connections = [c for c in reader.connections if c.topic in TOPICS]
        for connection, _, raw in reader.messages(connections=connections):
            msg = store.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == '/scene/obstacles':
                scene = _obstacles(msg, scene)
                continue
            order = [list(msg.joint_names).index(name) for name in NAMES]
            times = np.array([_seconds(p.time_from_start) for p in msg.points])
            positions = np.array([np.asarray(p.positions)[order] for p in msg.points])
            commands.append((times, positions, dict(scene)))
    return commands


def _obstacles(msg, scene):
    """Apply a MarkerArray (ADD, DELETE, DELETEALL; body_radius=<m> in text) to ``scene``."""
    scene = dict(scene)
    for marker in msg.markers:
        key = (marker.ns, marker.id)
        if marker.action == 3:
            scene = {}
        elif marker.action == 2:
            scene.pop(key, None)
        else:
            body = (float(marker.text.split('=')[1]) if marker.text.startswith('body_radius=')
                    else None)
            centre = [marker.pose.position.x, marker.pose.position.y, marker.pose.position.z]
            scene[key] = Obstacle(center=centre, radius=marker.scale.x / 2, kind=marker.ns,
                                  body_radius=body)
    return scene


def _simulator(force_scale=1.0):
    return ArmSimulator(share_path('urdf', 'baxter_left_arm.urdf'),
                        share_path('urdf', 'table.urdf'), NAMES,
                        time_step=PERIOD / SUBSTEPS, force_scale=force_scale)


def _body_distance(sim):
    """Return the arm's smallest distance to an object's body (m; inf beyond 5 cm)."""
    gaps = [c['body_distance'] for c in sim.contacts(margin=0.05)
            if c['body_distance'] is not None]
    return min(gaps, default=np.inf)


def replay(times, positions, obstacles, kin, scheme):
    """Execute one command in a fresh simulator; return its figures (dict).

    ``scheme`` is ``'now'`` (sim_node's command) or ``'before'`` (the naive one).
    """
    sim = _simulator(FORCE_SCALE if scheme == 'now' else 1.0)
    planned_sim = _simulator()
    try:
        sim.set_obstacles(obstacles)
        planned_sim.set_obstacles(obstacles)
        plan = TrajectoryPlan(times, positions)
        sim.reset_joints(positions[0])
        step = PERIOD / SUBSTEPS
        executed, planned, efforts = [], [], []
        body, planned_body = np.inf, np.inf
        count = int(np.ceil((plan.duration + SETTLE) / step))
        started = time.perf_counter()
        for index in range(count):
            if scheme == 'now':
                sim.command(*plan.command(index * step, step))
            else:
                sim.command(*plan.sample((index + 1) * step))
            sim.step()
            target, _ = plan.sample((index + 1) * step)
            state = sim.joint_state()
            executed.append(state[0])
            planned.append(target)
            efforts.append(np.abs(state[2]) / sim.effort_limits)
            body = min(body, _body_distance(sim))
            planned_sim.reset_joints(target)
            planned_body = min(planned_body, _body_distance(planned_sim))
        seconds = time.perf_counter() - started
    finally:
        sim.close()
        planned_sim.close()
    executed, planned = np.array(executed), np.array(planned)
    spheres = np.linalg.norm(kin.collision_spheres(executed)[0]
                             - kin.collision_spheres(planned)[0], axis=-1)
    return {'joint_error': float(np.max(np.abs(executed - planned))),
            'tool_deviation': float(np.max(np.linalg.norm(
                kin.fk(executed) - kin.fk(planned), axis=-1))),
            'link_deviation': float(np.max(spheres)), 'body': body,
            'planned_body': planned_body,
            'final_error': float(np.max(np.abs(executed[-1] - positions[-1]))),
            'effort': float(np.max(efforts)), 'ms_per_step': seconds / count * 1e3}


def _mm(value):
    return '-' if not np.isfinite(value) else f'{value * 1e3:+.1f}'


def main(argv=None):
    """Print the tracking tables of a demo bag."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', nargs='?', default='out/demo/bag', help='the demo bag folder')
    args = parser.parse_args(argv)
    if not Path(args.bag).is_dir():
        sys.exit(f'{args.bag}: no such bag folder; run `make demo` first')
    kin = ArmKinematics.baxter_left()
    commands = read_bag(args.bag)
    for scheme, title in (('before', 'before (step end + slope, URDF effort limits)'),
                          ('now', f'now (step start + mean velocity, {FORCE_SCALE:g}x the '
                                  'effort limits)')):
        print(f'\n### Tracking {title}\n')
        print('| command | max joint error (mrad) | max tool deviation (mm) | max link '
              'deviation (mm) | body distance executed / planned (mm) | final error (rad) '
              '| max torque / effort limit | replay ms per physics step |')
        print('|---|---|---|---|---|---|---|---|')
        for number, (times, positions, obstacles) in enumerate(commands, 1):
            r = replay(times, positions, obstacles, kin, scheme)
            print(f'| {number} | {r["joint_error"] * 1e3:.2f} | {r["tool_deviation"] * 1e3:.2f} '
                  f'| {r["link_deviation"] * 1e3:.2f} | {_mm(r["body"])} / '
                  f'{_mm(r["planned_body"])} | {r["final_error"]:.4f} | {r["effort"]:.1f} | '
                  f'{r["ms_per_step"]:.3f} |')


if __name__ == '__main__':
    main()
