"""How much of a human-like correction's error e the reward model can express at all.

The learning error ``e = (1/T) sum_t |ybar(t) - y(t)|^2`` compares joint angles, but every
reward feature but the imitation term sees only the tool point (``rewards.features``): the
person's arm posture (the elbow swung about the shoulder-wrist line, the wrist rolled about
the tool axis) is invisible to the model. This bench measures, per correction, the e that is
left even for a robot that reproduces the person's tool path, tool axis and pace *exactly*
while keeping its own posture: at every sample, the person's tool point and axis solved by IK
from the robot's own configuration, the null space pulled towards it
(``ArmKinematics.inverse``). That e is a yardstick for the learning curves' e(10)/e(0), not a
strict bound (weights with a low imitation weight on a joint let it drift, by chance towards
the person's posture or away from it): a learner can bring e below it only where the
reward features happen to move the elbow the person's way.

Columns: e(0) of the correction against the robot's adaptation under the initial weights (as
the learning curves start), the posture-only e of the exactly reproduced tool path, their
ratio (the learning curves' e(10)/e(0) cannot be expected below it), and e with only the
pace aligned (``learning.align_feedback``: the person's correction re-timed by the robot's
tool progress). **All corrections are synthetic** (``coadapt_ros.synthetic.human_corrections``,
seeded as ``coadapt-experiments --seed S`` seeds its curves).

Run: ``.venv/bin/python bench/bench_correction_floor.py [--seeds 0,1,2]
[--scenarios leaking_bottle,knife]`` (about 10 s per correction).
"""

import argparse
import sys

import numpy as np

from coadapt_ros.apps import experiments
from coadapt_ros import learning
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.rewards import RewardWeights
from coadapt_ros.scene import load_scenario


def same_tool_own_posture(kin, feedback, robot):
    """Return the robot's configurations that put the tool where ``feedback`` puts it.

    Parameters
    ----------
    kin : ArmKinematics
    feedback, robot : numpy.ndarray, shape (T, 7)
        The person's correction and the robot's trajectory.

    Returns
    -------
    numpy.ndarray, shape (T, 7)
        Per sample, IK of the feedback's tool point and tool axis from (and pulled towards)
        the robot's own configuration.
    """
    out = np.empty_like(feedback)
    for t, (wanted, own) in enumerate(zip(feedback, robot)):
        pose = kin.pose(wanted)
        out[t], _ = kin.inverse(pose[:3, 3], own, tool_axis=pose[:3, 2], axis_weight=1.0,
                                q_rest=own, max_iter=400)
    return out


def main(argv=None):
    """Print one markdown row per seed and scenario."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', default='0,1,2', help='comma-separated seeds')
    parser.add_argument('--scenarios', default='leaking_bottle,knife',
                        help=f'comma-separated, of {", ".join(experiments.EXPERIMENTS)}')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    kin = ArmKinematics.baxter_left()
    pipeline = experiments.Pipeline(kin, experiments.promp_imitation())
    print('| seed | scenario | e(0) | posture-only e | ratio | e, pace aligned | '
          'tool error of the reproduction (mm) |')
    print('|---|---|---|---|---|---|---|')
    for seed in (int(s) for s in args.seeds.split(',')):
        user = simulated_user.SimulatedUser(alpha=0.5, noise=0.0, seed=seed,
                                            adapter=pipeline.oracle)
        for name in args.scenarios.split(','):
            scene, start, goal = load_scenario(experiments.EXPERIMENTS[name].file)
            situation = pipeline.situation(scene, start, goal)
            robot = pipeline.adapt(situation, RewardWeights.initial().for_kinds(
                scene.obstacle_kinds()))
            feedback = experiments.correction('human', pipeline, user, robot, situation,
                                              np.random.default_rng(seed))
            error = learning.learning_error(feedback, robot)
            reproduced = same_tool_own_posture(kin, feedback, robot)
            floor = learning.learning_error(feedback, reproduced)
            paced = learning.learning_error(learning.align_feedback(feedback, robot, kin),
                                            robot)
            miss = np.max(np.linalg.norm(kin.fk(reproduced) - kin.fk(feedback), axis=1))
            print(f'| {seed} | {name} | {error:.3f} | {floor:.3f} | {floor / error:.2f} | '
                  f'{paced:.3f} | {1000 * miss:.1f} |', flush=True)


if __name__ == '__main__':
    main()
