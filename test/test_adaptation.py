"""Movement adaptation: collisions cleared, constraints verified, preferences obeyed."""

import numpy as np
import pytest

from coadapt_ros.adaptation import adapt, AdaptationConfig, verify
from coadapt_ros.rewards import reward, RewardWeights
from coadapt_ros.scene import load_scenario, Obstacle

SAMPLES = 120


def lifted_transfer(kin, start, goal, samples=SAMPLES, lift=0.12):
    """Imitation stand-in: IK along a lifted table-top path from start to goal (T, 7)."""
    tool_start, tool_goal = kin.fk(start), kin.fk(goal)
    tau = np.linspace(0.0, 1.0, samples)
    phase = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    path = tool_start + (tool_goal - tool_start) * phase[:, None]
    path[:, 2] += lift * np.sin(np.pi * phase)
    q = np.array(start, dtype=float)
    out = [q]
    for point in path[1:-1]:
        q, _ = kin.inverse(point, q, tool_axis=(0, 0, -1))
        out.append(q)
    out.append(np.array(goal, dtype=float))
    y_D = np.array(out)
    var_D = 0.02 + 0.3 * np.sin(np.pi * tau)[:, None] ** 2 * np.ones(7)
    return y_D, var_D


@pytest.fixture(scope='module')
def bowl_task(kin):
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    y_D, var_D = lifted_transfer(kin, start, goal)
    return scene, y_D, var_D


def _weights(block=(0.0, 0.0, 0.0, 0.0), kind='bowl'):
    base = RewardWeights.initial()
    return RewardWeights(base.w_D, base.w_C, {kind: block})


def _passing(result, obstacle):
    """Return the tool point, relative to the centre, where the path passes the obstacle.

    The transfer runs along -y, so the path passes the obstacle where its y crosses the
    centre's y.
    """
    rel = result.tool_path - obstacle.center
    crossing = np.flatnonzero((rel[:-1, 1] > 0) & (rel[1:, 1] <= 0))
    assert crossing.size == 1
    return rel[crossing[0]]


def test_imitation_collides_and_adaptation_clears_the_bowl(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    assert not verify(y_D, y_D, scene, kin).ok  # the imitation goes through the bowl
    result = adapt(y_D, var_D, scene, _weights(), kin)
    assert result.success and result.status == 'converged', result.reason
    y = result.trajectory
    assert y.shape == y_D.shape
    clearance = np.linalg.norm(kin.fk(y) - scene.obstacles[0].center, axis=1)
    assert clearance.min() >= scene.obstacles[0].radius - 1e-3
    assert result.min_clearance[0] >= -1e-3
    assert np.all(kin.within_limits(y))
    np.testing.assert_array_equal(y[0], y_D[0])
    assert np.max(np.abs(y[-1] - y_D[-1])) <= 1e-4
    assert result.table_clearance >= -1e-3
    steps = np.abs(np.diff(y, axis=0))
    assert np.all(steps <= kin.velocity_limits * 10.0 / (SAMPLES - 1) + 1e-9)
    assert verify(y, y_D, scene, kin).ok
    assert result.reward == pytest.approx(reward(y, y_D, var_D, scene, _weights(), kin))
    assert result.step_times.size == result.sqp_iterations.size > 0
    assert result.qp_solves >= result.step_times.size


def test_adaptation_figure_is_written(bowl_task, kin, tmp_path):
    from coadapt_ros.plots.adaptation import plot_adaptation

    scene, y_D, var_D = bowl_task
    result = adapt(y_D, var_D, scene, _weights(), kin, AdaptationConfig(mode='whole'))
    path = plot_adaptation(kin, scene, {'imitation': y_D, 'adapted': result.trajectory},
                           tmp_path / 'adaptation.png', duration=10.0)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with pytest.raises(ValueError, match='shape'):
        plot_adaptation(kin, scene, {'bad': y_D[:, :3]}, tmp_path / 'bad.png')


def test_whole_trajectory_mode_and_slsqp_reference_agree(kin):
    scene, start, goal = load_scenario('knife_duck')
    y_D, var_D = lifted_transfer(kin, start, goal, samples=40)
    weights = _weights(kind='duck')
    results = {}
    # the authors' MPC (the whole window applied, step = T_p) keeps SLSQP to four windows
    for name, config in {'mpc': AdaptationConfig(step=11),
                         'whole': AdaptationConfig(mode='whole'),
                         'slsqp': AdaptationConfig(step=11, solver='slsqp',
                                                   time_limit=600.0)}.items():
        results[name] = adapt(y_D, var_D, scene, weights, kin, config)
        assert results[name].success, (name, results[name].reason)
        assert results[name].solver == config.solver
    reference = results['slsqp'].reward
    for name in ('mpc', 'whole'):
        assert results[name].reward >= reference - 0.01 * abs(reference)


def test_upward_preference_passes_above_sideways_goes_around(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    bowl = scene.obstacles[0]
    above = adapt(y_D, var_D, scene, _weights((0.0, 0.0, 0.0, 100.0)), kin)
    around = adapt(y_D, var_D, scene, _weights((0.0, -100.0, 0.0, 0.0)), kin)
    assert above.success and around.success, (above.reason, around.reason)
    rel_above, rel_around = _passing(above, bowl), _passing(around, bowl)
    # above: over the sphere's top, more up than sideways
    assert rel_above[2] > bowl.radius and rel_above[2] > 2.0 * abs(rel_above[0])
    # around: beside the sphere on the -x side the weight asked for, below its top
    assert rel_around[0] < -bowl.radius and abs(rel_around[0]) > 2.0 * abs(rel_around[2])


def test_several_obstacles_are_all_cleared(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    path = kin.fk(y_D)
    obstacles = (Obstacle(path[40] + [0.0, 0.0, -0.03], 0.08, 'cup'),
                 Obstacle(path[60] + [0.02, 0.0, -0.04], 0.1, 'bowl'),
                 Obstacle(path[85] + [-0.02, 0.0, -0.02], 0.07, 'cup', body_radius=0.03))
    crowded = scene.with_obstacles(obstacles)
    reasons = verify(y_D, y_D, crowded, kin).reason.split(';')
    assert sum('penetrated' in reason for reason in reasons) == 3
    result = adapt(y_D, var_D, crowded, RewardWeights.initial(('bowl', 'cup')), kin)
    assert result.success, result.reason
    assert set(result.min_clearance) == {0, 1, 2}
    assert min(result.min_clearance.values()) >= -1e-3


def test_active_set_rounds_give_the_osqp_solution_with_fewer_osqp_calls(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    path = kin.fk(y_D)
    crowded = scene.with_obstacles((Obstacle(path[45] + [0.0, 0.0, -0.03], 0.08, 'cup'),
                                    Obstacle(path[70] + [0.02, 0.0, -0.04], 0.1, 'bowl')))
    weights = RewardWeights(30.0 * np.ones(7), 10.0,
                            {'cup': (2.0, 0.0, 0.0, 30.0), 'bowl': (1.0, 20.0, 0.0, 0.0)})
    exact = adapt(y_D, var_D, crowded, weights, kin)
    osqp_only = adapt(y_D, var_D, crowded, weights, kin, AdaptationConfig(active_set_rounds=0))
    assert exact.success and osqp_only.success
    np.testing.assert_allclose(exact.trajectory, osqp_only.trajectory, atol=1e-6)
    assert exact.reward == pytest.approx(osqp_only.reward, rel=1e-8)
    # the constrained windows were solved without ADMM: far fewer OSQP iterations in all
    assert exact.qp_iterations < 0.5 * osqp_only.qp_iterations


def test_goal_inside_an_obstacle_fails_clearly(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    trapped = scene.with_obstacles((Obstacle(kin.fk(y_D[-1]), 0.05, 'bowl'),))
    result = adapt(y_D, var_D, trapped, _weights(), kin)
    assert not result.success
    assert result.status == 'invalid_input'
    assert 'goal' in result.reason and 'inside obstacle 0' in result.reason
    below = scene.with_obstacles(()).__class__(table=type(scene.table)(surface_height=0.5))
    result = adapt(y_D, var_D, below, _weights(), kin)
    assert result.status == 'invalid_input' and 'below the table' in result.reason


def test_same_input_gives_the_same_output(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    weights = _weights((5.0, 0.0, 20.0, 10.0))
    first = adapt(y_D, var_D, scene, weights, kin)
    second = adapt(y_D, var_D, scene, weights, kin)
    np.testing.assert_array_equal(first.trajectory, second.trajectory)
    assert first.reward == second.reward and first.qp_iterations == second.qp_iterations


def test_without_obstacles_the_optimum_is_the_smoothed_imitation(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    free = scene.with_obstacles(())
    weights = RewardWeights.initial()
    whole = adapt(y_D, var_D, free, weights, kin, AdaptationConfig(mode='whole'))
    assert whole.success, whole.reason
    # no constraint is active: per joint, min sum w (y - y_D)^2 + w_C sum (y_t - y_t-1)^2
    # with both ends fixed is one tridiagonal linear solve
    inner = np.arange(1, SAMPLES - 1)
    w = weights.w_D * np.exp(-var_D)
    expected = y_D.copy()
    for joint in range(7):
        lap = (np.diag(w[inner, joint] + 2 * weights.w_C)
               - weights.w_C * (np.eye(inner.size, k=1) + np.eye(inner.size, k=-1)))
        rhs = w[inner, joint] * y_D[inner, joint]
        rhs[0] += weights.w_C * y_D[0, joint]
        rhs[-1] += weights.w_C * y_D[-1, joint]
        expected[inner, joint] = np.linalg.solve(lap, rhs)
    np.testing.assert_allclose(whole.trajectory, expected, atol=1e-6)
    mpc = adapt(y_D, var_D, free, weights, kin)
    assert mpc.success
    assert mpc.reward >= reward(y_D, y_D, var_D, free, weights, kin)
    np.testing.assert_allclose(mpc.trajectory, expected, atol=1e-3)


def test_states_and_actions_follow_the_dynamics(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    config = AdaptationConfig(step=4, A=0.8 * np.eye(7), B=2.0 * np.eye(7))
    result = adapt(y_D, var_D, scene, _weights(), kin, config)
    assert result.success, result.reason
    z, a = result.states, result.actions
    np.testing.assert_allclose(result.trajectory, y_D + z, atol=1e-12)  # C = I
    np.testing.assert_allclose(z[1:], z[:-1] @ config.A.T + a @ config.B.T, atol=1e-12)


def test_time_limit_is_reported(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    result = adapt(y_D, var_D, scene, _weights(), kin, AdaptationConfig(time_limit=1e-4))
    assert result.status == 'time_limit' and not result.success
    assert result.trajectory.shape == y_D.shape


def test_verify_names_each_violation(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    bad = y_D.copy()
    bad[-1] += 0.01
    bad[50, 0] = kin.upper[0] + 0.1
    check = verify(bad, y_D, scene, kin)
    assert not check.ok
    for words in ('penetrated', 'goal', 'joint limits', 'velocity'):
        assert words in check.reason
    assert check.clearance.shape == (SAMPLES, 1)


def test_the_checks_name_bad_input(bowl_task, kin):
    from coadapt_ros.adaptation import body_check, endpoint_problems
    scene, y_D, _ = bowl_task
    for check in (lambda s, k, c: verify(y_D, y_D, s, k, c),
                  lambda s, k, c: body_check(y_D, s, k, c),
                  lambda s, k, c: endpoint_problems(y_D, s, k, c)):
        with pytest.raises(ValueError, match='scene must be a Scene, got dict'):
            check({'obstacles': []}, kin, None)
        with pytest.raises(ValueError, match='kin must be'):
            check(scene, None, None)
        with pytest.raises(ValueError, match='config must be an AdaptationConfig, got dict'):
            check(scene, kin, {'check_step': 0.01})
    # the same calls with good input give their values (y_D against itself)
    checked = verify(y_D, y_D, scene, kin, None)
    assert checked.terminal_error == 0.0 and checked.limit_violation == 0.0
    assert checked.clearance.shape == (SAMPLES, 1) and not checked.ok   # it crosses the bowl
    assert checked.min_clearance[0] < 0.0
    bodies = body_check(y_D, scene, kin, None)
    assert bodies.clearances.shape == (SAMPLES, 1)
    assert bodies.clearance <= bodies.clearances.min() + 1e-12   # chords included
    assert endpoint_problems(y_D, scene, kin, None) == []
    nan = y_D.copy()
    nan[5, 2] = np.nan
    with pytest.raises(ValueError, match='trajectory contains NaN'):
        body_check(nan, scene, kin)   # was numpy's 'repeats may not contain negative values'
    with pytest.raises(ValueError, match='trajectory must have shape'):
        body_check(y_D[:0], scene, kin)
    with pytest.raises(ValueError, match='array of numbers'):
        body_check([[0.0] * 7, 'x'], scene, kin)
    start = body_check(y_D[[0]], scene, kin)   # one sample (an end) is checked
    assert start.clearances.shape == (1, 1) and start.problems == []
    assert start.clearance == pytest.approx(bodies.clearances[0, 0])


def test_bad_inputs_raise(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    weights = _weights()
    with pytest.raises(ValueError, match='var_D'):
        adapt(y_D, var_D[:-1], scene, weights, kin)
    nan = y_D.copy()
    nan[3, 3] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        adapt(nan, var_D, scene, weights, kin)
    with pytest.raises(ValueError, match='shape'):
        adapt(y_D[:, :6], var_D, scene, weights, kin)
    with pytest.raises(ValueError, match='weights'):
        adapt(y_D, var_D, scene, {'w_D': 1}, kin)
    with pytest.raises(ValueError, match='mode'):
        AdaptationConfig(mode='fast')
    with pytest.raises(ValueError, match='step'):
        AdaptationConfig(step=20)
    with pytest.raises(ValueError, match='C must be'):
        AdaptationConfig(C=np.zeros((7, 7)))
    original = y_D.copy()
    adapt(y_D, var_D, scene, weights, kin, AdaptationConfig(mode='whole'))
    np.testing.assert_array_equal(y_D, original)  # inputs are not modified


@pytest.mark.parametrize('kwargs, message', [
    ({'time_limit': '5'}, 'time_limit must be a number'),
    ({'duration': None}, 'duration must be a number'),
    ({'accept_ratio': 'a'}, 'accept_ratio must be a number'),
    ({'obstacle_margin': 'a'}, 'obstacle_margin must be a number'),
    ({'trust_region': True}, 'trust_region must be a number'),
    ({'velocity_limits': 'no'}, 'velocity_limits must be True or False'),
    ({'whole_fallback': 1}, 'whole_fallback must be True or False'),
    ({'osqp_scaling': -1}, 'osqp_scaling must be an integer >= 0'),
    ({'horizon': 5.0}, 'horizon must be a positive integer'),
])
def test_config_rejects_settings_of_the_wrong_type(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AdaptationConfig(**kwargs)


def test_adapt_rejects_wrong_types_and_keeps_read_only_inputs(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    weights = _weights()
    for bad in (None, 'kin'):
        with pytest.raises(ValueError, match='kin must be an ArmKinematics'):
            adapt(y_D, var_D, scene, weights, bad)
    with pytest.raises(ValueError, match='scene must be a Scene'):
        adapt(y_D, var_D, scene.to_dict(), weights, kin)
    with pytest.raises(ValueError, match='config must be an AdaptationConfig'):
        adapt(y_D, var_D, scene, weights, kin, {'horizon': 5})
    with pytest.raises(ValueError, match=r'y_D must be a \(T, 7\) array of numbers'):
        adapt([[0.0] * 7, [0.0] * 6], var_D, scene, weights, kin)
    frozen_y, frozen_var = y_D.copy(), var_D.copy()
    frozen_y.setflags(write=False)
    frozen_var.setflags(write=False)
    config = AdaptationConfig(mode='whole')
    result = adapt(frozen_y, frozen_var, scene, weights, kin, config)
    np.testing.assert_array_equal(frozen_y, y_D)
    assert result.success == adapt(y_D, var_D, scene, weights, kin, config).success


def test_a_goal_outside_the_joint_limits_is_invalid_input(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    outside = y_D.copy()
    outside[-1, 3] = kin.upper[3] + 0.5
    result = adapt(outside, var_D, scene, _weights(), kin)
    assert not result.success and result.status == 'invalid_input'
    assert 'goal' in result.reason and 'joint limits' in result.reason
    assert np.all(np.isfinite(result.trajectory))


def test_end_inside_the_table_margin_fails_clearly(bowl_task, kin):
    """An end above the table but closer than table_margin is named, not a vague miss."""
    scene, y_D, var_D = bowl_task
    lowest = min(kin.fk(y_D[0])[2], kin.fk(y_D[-1])[2]) - scene.table.surface_height
    config = AdaptationConfig(table_margin=lowest + 0.005)
    result = adapt(y_D, var_D, scene, _weights(), kin, config)
    assert not result.success and result.status == 'invalid_input'
    assert 'less than the table margin' in result.reason


def test_failed_mpc_falls_back_to_the_whole_trajectory_sqp(bowl_task, kin, monkeypatch):
    """An MPC run that cannot verify is re-solved whole, and the result says so."""
    from coadapt_ros.adaptation import driver
    from coadapt_ros.adaptation.results import RunResult

    scene, y_D, var_D = bowl_task
    real_drive = driver.drive

    def mpc_stuck(problem, solver, deadline):  # the MPC gives up on the colliding imitation
        if problem.config.mode == 'mpc':
            return RunResult(problem.y_D.copy(), 'iteration_limit', 'stuck', np.zeros(0),
                             np.zeros(0, dtype=int), 0, 0)
        return real_drive(problem, solver, deadline)

    monkeypatch.setattr(driver, 'drive', mpc_stuck)
    off = adapt(y_D, var_D, scene, _weights(), kin, AdaptationConfig(whole_fallback=False))
    assert not off.success and off.mode == 'mpc'
    rescued = adapt(y_D, var_D, scene, _weights(), kin)
    assert rescued.success and rescued.mode == 'whole'
    assert 'whole-trajectory SQP fallback' in rescued.reason
    assert min(rescued.min_clearance.values()) >= -1e-3


def test_a_failed_fallback_counts_in_the_reported_time(bowl_task, kin, monkeypatch):
    """When the fallback fails too, total_time still covers both runs (MPC and fallback)."""
    import time

    from coadapt_ros.adaptation import driver
    from coadapt_ros.adaptation.results import RunResult

    scene, y_D, var_D = bowl_task

    def both_stuck(problem, solver, deadline):
        if problem.config.mode == 'whole':
            time.sleep(0.3)   # the fallback's (failed) work
        return RunResult(problem.y_D.copy(), 'iteration_limit', 'stuck', np.zeros(0),
                         np.zeros(0, dtype=int), 0, 0)

    monkeypatch.setattr(driver, 'drive', both_stuck)
    result = adapt(y_D, var_D, scene, _weights(), kin)
    assert not result.success and result.mode == 'mpc' and 'stuck' in result.reason
    assert result.total_time >= 0.3


def test_adapt_runs_blas_on_one_thread_and_restores_it(bowl_task, kin, monkeypatch):
    """Inside adapt() every BLAS library runs one thread; afterwards the count is restored.

    (Small matrices gain nothing from a second thread, and OpenBLAS's threads stall each
    other where the other cores are busy.)
    """
    import threadpoolctl

    from coadapt_ros.adaptation import driver

    def blas_threads():
        return {pool['num_threads'] for pool in threadpoolctl.threadpool_info()
                if pool['user_api'] == 'blas'}

    scene, y_D, var_D = bowl_task
    seen = []
    drive = driver.drive

    def recording(problem, solver, deadline):
        seen.append(blas_threads())
        return drive(problem, solver, deadline)

    monkeypatch.setattr(driver, 'drive', recording)
    with threadpoolctl.threadpool_limits(limits=2, user_api='blas'):
        assert blas_threads() == {2}
        assert adapt(y_D, var_D, scene, _weights(), kin).success
        assert blas_threads() == {2}
    assert seen and all(threads == {1} for threads in seen)


@pytest.mark.parametrize('press_on_limit', [False, True])
def test_duality_bound_equals_the_next_qp_gain_where_the_model_is_exact(bowl_task, kin,
                                                                        press_on_limit):
    from coadapt_ros.adaptation.certificates import next_gain_bound, residual
    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem
    from coadapt_ros.adaptation.qp import WindowQP

    scene, y_D, var_D = bowl_task
    free = scene.with_obstacles(())   # initial weights, no obstacles: P is the same everywhere
    y_D = y_D.copy()
    if press_on_limit:  # the wrist roll (it leaves the tool point) beyond its upper limit
        y_D[:, 6] = kin.upper[6] + 0.05
    problem = Problem(y_D, var_D, free, RewardWeights.initial(), kin, AdaptationConfig())
    qp = WindowQP(problem, 11, terminal=False)
    times = np.arange(41, 52)
    start = kin.clip(y_D[times] + 0.02 * np.sin(np.arange(11))[:, None] - 0.02)
    start[:, 6] = np.minimum(start[:, 6], kin.upper[6] - 0.1)   # the QP moves onto the limit
    y_fixed = start[0]
    lin = linearise(problem, times[0], y_fixed, start, times[-1] + 1)
    solution = qp.solve(lin, 0.2, 100.0, None)
    duals = solution.duals
    assert (duals[:qp.n_y] > 0).any() == press_on_limit
    half = lin.moved(0.5 * solution.step)  # feasible: convex
    bound = next_gain_bound(qp, half, duals, residual(qp, half, duals))
    merit, cost, violation = problem.merit(half, 100.0, False)
    assert violation == 0.0
    gain = merit - (cost + qp.solve(half, 0.2, 100.0, None).value)
    assert gain > 1e-3   # half a step left: something to gain
    # the same optimum and multipliers: weak duality holds with equality
    assert bound == pytest.approx(gain, rel=1e-6)


def test_certificate_residual_counts_the_active_body_rows(bowl_task, kin):
    """At the QP's own iterate the residual is -P dY (stationarity) only with the body rows."""
    import scipy.sparse as sp

    from coadapt_ros.adaptation.certificates import body_terms, residual
    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem
    from coadapt_ros.adaptation.qp import WindowQP

    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    problem = Problem(y_D, var_D, scene, RewardWeights.initial(('cup',)), kin,
                      AdaptationConfig())
    qp = WindowQP(problem, 11, terminal=False, body=True)
    t0 = y_D.shape[0] // 2 - 5   # the wrist passes through the object here
    lin = linearise(problem, t0, y_D[t0 - 1], y_D[t0:t0 + 11], t0 + 11)
    solution = qp.solve(lin, 0.2, 100.0, None)
    body = body_terms(qp, lin, solution.duals)
    assert body is not None and (body[1] < 0).all()   # active lower bounds
    assert (body[0] > 0).any()   # rows that also move the sample before (segments)
    lay = qp.layout
    upper = sp.csc_matrix((qp.p_values[lay.p_perm], lay.p_indices, lay.p_indptr),
                          shape=(qp.n, qp.n)).toarray()
    hessian = (upper + upper.T - np.diag(upper.diagonal()))[:qp.n_y, :qp.n_y]
    stationary = -(hessian @ solution.step.ravel())
    with_body = residual(qp, lin, solution.duals, body).ravel()
    assert with_body == pytest.approx(stationary, abs=1e-6)
    without = residual(qp, lin, solution.duals).ravel()
    assert abs(without - stationary).max() > 1e-3


def test_active_set_rounds_one_change_at_a_time_give_the_osqp_solution(bowl_task, kin,
                                                                       monkeypatch):
    """Rounds that change one row each (after the full exchanges) end at OSQP's optimum."""
    from coadapt_ros.adaptation import qp_solvers
    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem
    from coadapt_ros.adaptation.qp import WindowQP

    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    problem = Problem(y_D, var_D, scene, RewardWeights.initial(('cup',)), kin,
                      AdaptationConfig())
    qp = WindowQP(problem, 11, terminal=False, body=True)
    rounds, osqp = qp.solvers
    monkeypatch.setattr(qp_solvers, 'FULL_ROUNDS', 0)   # only single changes
    solved = 0
    for t0 in range(40, 66, 5):   # windows where the wrist meets the object (at 60)
        lin = linearise(problem, t0, y_D[t0 - 1], y_D[t0:t0 + 11], t0 + 11)
        qp.assemble(lin, 0.2, 100.0)
        exact = rounds.solve(None, 60)
        reference = osqp.solve(None)
        if exact is None:
            continue
        solved += 1
        assert exact.value == pytest.approx(reference.value, rel=1e-4, abs=1e-8)
        np.testing.assert_allclose(exact.step, reference.step, atol=1e-4)
    assert solved >= 3


def test_verify_checks_speeds_on_the_times_actually_sent(kin):
    """The same points on even times pass; 199 segments squeezed into 0.3 s do not."""
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    free = scene.__class__(obstacles=[], table=scene.table, manipulated=scene.manipulated)
    y = start + (goal - start) * np.linspace(0.0, 1.0, 200)[:, None]
    assert verify(y, y, free, kin, times=np.linspace(0.0, 10.0, 200)).ok
    uneven = np.concatenate([np.linspace(0.0, 0.3, 199), [10.0]])
    config = AdaptationConfig(duration=10.0)  # what the uniform check would assume
    assert verify(y, y, free, kin, config).ok
    check = verify(y, y, free, kin, config, times=uneven)
    assert not check.ok and 'times sent' in check.reason and 'left_s0' in check.reason
    assert check.velocity_violation > 0.0
    for bad, words in ((uneven[:-1], '200 entries'), (uneven[::-1], 'increase strictly'),
                       (np.full(200, np.nan), 'finite')):
        with pytest.raises(ValueError, match=words):
            verify(y, y, free, kin, times=bad)


# ---------------------------------------------------------------------- whole arm
def _wrist_case(kin, bowl_task):
    """Return a small object where the wrist (the w1 joint) passes, the tool ~0.25 m below.

    The tool-point constraint never fires: the object sits far outside its d_k.
    """
    scene, y_D, var_D = bowl_task
    t = y_D.shape[0] // 2
    wrist = kin.skeleton(y_D[t])[5]   # the w1 joint origin, on the forearm's end
    tool = kin.fk(y_D[t])
    assert 0.2 < np.linalg.norm(wrist - tool) < 0.3
    obstacle = Obstacle(wrist, 0.05, 'cup', body_radius=0.03)
    return scene.with_obstacles([obstacle]), y_D, var_D


def _skeleton_clearance(kin, trajectory, scene):
    """Return the smallest distance of the link skeleton to an object's body surface (m)."""
    skeleton = kin.skeleton(trajectory)                         # (T, 8, 3)
    share = np.linspace(0.0, 1.0, 21)[:, None, None, None]
    points = (skeleton[None, :, :-1] * (1 - share) + skeleton[None, :, 1:] * share)
    centers, _ = scene.obstacle_arrays()
    dist = np.linalg.norm(points[..., None, :] - centers, axis=-1) - scene.body_radii()
    return float(dist.min())


def test_wrist_case_tool_only_passes_through_and_whole_arm_clears(bowl_task, kin):
    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    weights = RewardWeights.initial(('cup',))
    tool_only = adapt(y_D, var_D, scene, weights, kin, AdaptationConfig(whole_arm=False))
    assert tool_only.success   # the paper's constraints hold ...
    assert tool_only.min_clearance[0] > 0.1
    assert tool_only.body_clearance < -0.02   # ... and the forearm goes through the object
    assert _skeleton_clearance(kin, tool_only.trajectory, scene) < 0.0
    assert 'enters the body' in verify(tool_only.trajectory, y_D, scene, kin).reason
    whole = adapt(y_D, var_D, scene, weights, kin)
    assert whole.success, whole.reason
    assert whole.body_clearance >= -1e-3 and whole.body_table_clearance >= -1e-3
    assert _skeleton_clearance(kin, whole.trajectory, scene) >= -1e-3
    assert whole.min_clearance[0] > 0.0
    check = verify(whole.trajectory, y_D, scene, kin)
    assert check.ok and check.body_clearance == whole.body_clearance
    assert check.body_clearances.shape == (y_D.shape[0], 1)


def test_body_rows_are_the_linearised_gaps(bowl_task, kin):
    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem

    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    problem = Problem(y_D, var_D, scene, RewardWeights.initial(('cup',)), kin,
                      AdaptationConfig(body_check_distance=0.1))
    t0 = y_D.shape[0] // 2 - 5
    Y = y_D[t0:t0 + 11]
    lin = linearise(problem, t0, y_D[t0 - 1], Y, None)
    slots = lin.body_slots
    assert slots.any and slots.rows.shape == (11, problem.config.body_rows, 14)
    used = np.argwhere(slots.pairs >= 0)
    assert len(used) >= 11
    S, K = kin.n_spheres, problem.K
    rng = np.random.default_rng(12)
    direction = rng.normal(size=(11, 7))
    eps = 1e-6

    def gaps(Y_new):
        """Sample pairs, segment-midpoint pairs and the tool at the midpoints, flat (11, -)."""
        other = linearise(problem, t0, y_D[t0 - 1], Y_new, None)
        return np.concatenate([other.body_gap_all.reshape(11, -1),
                               other.mid_gap_all.reshape(11, -1), other.mid_tool_gap_all],
                              axis=1)

    plus, minus, gap = gaps(Y + eps * direction), gaps(Y - eps * direction), gaps(Y)
    kinds = set()
    for t, slot in used:
        pair = slots.pairs[t, slot]
        kind = min(pair // ((K + 1) * S), 2)
        kinds.add(kind)
        column = pair if kind < 2 else 2 * (K + 1) * S + (pair - 2 * (K + 1) * S)
        numeric = (plus[t, column] - minus[t, column]) / (2 * eps)
        row = slots.rows[t, slot]
        linear = row[7:] @ direction[t] + (row[:7] @ direction[t - 1] if t else 0.0)
        assert linear == pytest.approx(numeric, abs=1e-6)
        assert slots.lower[t, slot] == pytest.approx(-gap[t, column])
        if kind == 0:   # a sample pair does not move with the sample before
            assert np.all(row[:7] == 0.0)
    assert {0, 1} <= kinds   # sample and segment pairs are both modelled
    # free slots carry no row; the chosen pairs are the nearest of their rigid bodies
    free = slots.pairs < 0
    assert np.all(slots.rows[free] == 0.0) and np.all(np.isinf(slots.lower[free]))
    for t in range(11):
        assert (-slots.lower[t][~free[t]]).min() == pytest.approx(gap[t].min())


def test_whole_arm_changes_nothing_when_no_link_comes_near(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    # the tool's d_k matters (the sphere reaches 1 cm above the path), the small body not
    far = scene.with_obstacles([Obstacle(kin.fk(y_D[60]) - [0.0, 0.0, 0.09], 0.1, 'bowl',
                                         body_radius=0.01)])
    weights = RewardWeights.initial(('bowl',))
    # the hand stays 1.8 cm off the table; no segment rows (they also model the tool's d_k
    # between the samples, which the tool-only QP leaves to the verification)
    config = AdaptationConfig(body_check_distance=0.01, segment_rows=False)
    tool_only = adapt(y_D, var_D, far, weights, kin, replace_config(config, whole_arm=False))
    whole = adapt(y_D, var_D, far, weights, kin, config)
    assert tool_only.success and whole.success
    assert tool_only.min_clearance[0] < 0.01   # the tool constraint was active
    assert np.array_equal(tool_only.trajectory, whole.trajectory)
    assert whole.body_clearance > 0.01


def replace_config(config, **changes):
    import dataclasses

    return dataclasses.replace(config, **changes)


def test_start_inside_a_body_fails_clearly(bowl_task, kin):
    scene, y_D, var_D = bowl_task
    wrist = kin.skeleton(y_D[0])[6]
    blocked = scene.with_obstacles([Obstacle(wrist + [0.0, 0.0, 0.1], 0.12, 'cup',
                                             body_radius=0.05)])
    result = adapt(y_D, var_D, blocked, RewardWeights.initial(('cup',)), kin)
    assert result.status == 'invalid_input'
    assert 'start y_D(0): link' in result.reason and 'enters the body' in result.reason


# ---------------------------------------------------------------------- package structure
def test_endpoint_problems_names_the_start_and_goal_problems(bowl_task, kin):
    from coadapt_ros.adaptation import endpoint_problems

    scene, y_D, _ = bowl_task
    assert endpoint_problems(y_D, scene, kin) == []
    goal = scene.with_obstacles([Obstacle(kin.fk(y_D[-1]), 0.05, 'bowl', body_radius=0.02)])
    problems = endpoint_problems(y_D, goal, kin, AdaptationConfig(whole_arm=False))
    assert len(problems) == 1 and problems[0].startswith('goal y_D(T) puts the tool')


def test_schedules_commit_every_sample_once(kin):
    from coadapt_ros.adaptation.driver import windows

    for config in (AdaptationConfig(), AdaptationConfig(step=11), AdaptationConfig(step=4),
                   AdaptationConfig(mode='whole')):
        kept = []
        parts = list(windows(SAMPLES, config))
        for window in parts:
            assert window.times[0] == window.start + 1 and window.first == window.start + 1
            assert window.length >= min(config.horizon, SAMPLES - 1)   # never a short one
            assert window.terminal == (window is parts[-1])
            assert (window.rollout_time is None) == window.terminal
            kept.extend(window.times[:window.keep])
        assert kept == list(range(1, SAMPLES))


def test_iterates_are_frozen_and_their_values_belong_to_their_window(bowl_task, kin):
    """The window's place and fixed sample are fields of the iterate: no stale cache."""
    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem

    scene, y_D, var_D = bowl_task
    problem = Problem(y_D, var_D, scene, _weights(), kin, AdaptationConfig())
    Y = y_D[41:52] + 0.01
    lin = linearise(problem, 41, y_D[40], Y, 52)
    with pytest.raises(ValueError):
        lin.Y[0, 0] = 0.0
    first = lin.evaluation
    assert lin.evaluation is first   # cached
    other = linearise(problem, 41, y_D[40] + 0.05, Y, 52)
    assert other.evaluation.cost > first.cost   # a larger first step: more smoothness cost
    shifted = lin.shifted(53)
    fresh = linearise(problem, 42, Y[0], shifted.Y, 53)
    assert shifted.first == 42 and np.array_equal(shifted.y_fixed, Y[0])
    assert shifted.evaluation.cost == pytest.approx(fresh.evaluation.cost, rel=1e-12)
    np.testing.assert_allclose(shifted.evaluation.grad, fresh.evaluation.grad, atol=1e-12)


@pytest.mark.parametrize('terminal', [False, True])
def test_qp_layout_rows_are_the_window_constraints(bowl_task, kin, terminal):
    """A x of the assembled QP is each block's constraint function of x = [dY, s, e]."""
    import scipy.sparse as sp

    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem
    from coadapt_ros.adaptation.qp import WindowQP

    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    scene = scene.with_obstacles(scene.obstacles + bowl_task[0].obstacles)
    problem = Problem(y_D, var_D, scene, RewardWeights.initial(scene.obstacle_kinds()), kin,
                      AdaptationConfig(body_check_distance=0.1))
    L, K, first = 11, problem.K, y_D.shape[0] // 2 - 5
    if terminal:
        first = y_D.shape[0] - L
    lin = linearise(problem, first, y_D[first - 1], y_D[first:first + L],
                    None if terminal else first + L)
    qp = WindowQP(problem, L, terminal, body=True)
    qp.assemble(lin, 0.2, 100.0)
    lay = qp.layout
    A = sp.csc_matrix((qp.a_values[lay.a_perm], lay.a_indices, lay.a_indptr),
                      shape=(qp.m, qp.n))
    rng = np.random.default_rng(3)
    x = rng.normal(size=qp.n)
    dY, s = x[:qp.n_y].reshape(L, 7), x[qp.n_y:qp.n_y + qp.n_s]
    Ax = A @ x
    np.testing.assert_allclose(Ax[:qp.n_y], dY.ravel())
    velocity = dY.copy()
    velocity[1:] -= dY[:-1]
    r = lay.row_velocity
    np.testing.assert_allclose(Ax[r:r + qp.n_y], velocity.ravel())
    rows = np.concatenate([lin.obstacle_rows.reshape(K * L, 7), lin.jac[:, 2, :]])
    linear = np.einsum('ri,ri->r', rows, np.tile(dY, (K + 1, 1)))
    before = np.vstack([np.zeros((1, 7)), dY[:-1]])   # y_fixed does not move
    body = (np.einsum('tmi,ti->tm', lin.body_slots.rows[:, :, 7:], dY)
            + np.einsum('tmi,ti->tm', lin.body_slots.rows[:, :, :7], before)).ravel()
    r = lay.row_obstacle
    np.testing.assert_allclose(Ax[r:lay.row_slack], np.concatenate([linear, body]) + s)
    np.testing.assert_allclose(Ax[lay.row_slack:lay.row_terminal], s)
    assert lin.body_slots.any
    if terminal:
        e = x[qp.n_y + qp.n_s:]
        np.testing.assert_allclose(Ax[lay.row_terminal:], np.r_[dY[-1] - e, dY[-1] + e])
    assert qp.m == lay.row_terminal + (14 if terminal else 0)
    # P's dY block: the banded Cholesky factor U (U^T U = P) of the model's Hessian
    upper = sp.csc_matrix((qp.p_values[lay.p_perm], lay.p_indices, lay.p_indptr),
                          shape=(qp.n, qp.n)).toarray()[:qp.n_y, :qp.n_y]
    hessian = upper + np.triu(upper, 1).T
    band = qp.factor()
    U = np.zeros_like(hessian)
    for j in range(qp.n_y):
        for i in range(max(0, j - 7), j + 1):
            U[i, j] = band[7 + i - j, j]
    np.testing.assert_allclose(U.T @ U, hessian, rtol=1e-10, atol=1e-8)
    assert np.linalg.eigvalsh(hessian).min() > 0.0


def _segment_cut(kin):
    """Return a coarse imitation and an object its samples clear but one segment cuts.

    15 samples: the forearm moves ~7 cm per segment. A small object beside the middle
    segment's chord is 2 mm clear of every sample and 9 mm inside at the segment's middle.
    """
    from coadapt_ros.adaptation import body_check

    scene, start, goal = load_scenario('leaking_bottle_bowl')
    y_D, var_D = lifted_transfer(kin, start, goal, samples=15)
    j = y_D.shape[0] // 2
    centres, radii = kin.collision_spheres(y_D[[j, j + 1]])
    middle, _ = kin.collision_spheres(0.5 * (y_D[j] + y_D[j + 1]))
    far = np.linalg.norm(middle - kin.fk(y_D[j]), axis=1) > 0.15   # not the tool's spheres
    s = int(np.argmax(np.linalg.norm(centres[1] - centres[0], axis=1) * far))
    side = np.cross(centres[0, s] - centres[1, s], [0.0, 0.0, 1.0])
    centre = middle[s] + (radii[s] + 0.01) * side / np.linalg.norm(side)
    reach = np.linalg.norm(centres[:, s] - centre, axis=1).min() - 0.002
    body = reach - radii[s]
    cut = scene.with_obstacles([Obstacle(centre, body + 1e-3, 'cup', body_radius=body)])
    samples_only = body_check(y_D, cut, kin, AdaptationConfig(check_step=10.0))
    assert samples_only.clearance > 1e-3 and not samples_only.problems
    return cut, y_D, var_D, j


def test_verify_checks_the_chords_between_the_samples(kin):
    scene, y_D, var_D, j = _segment_cut(kin)
    check = verify(y_D, y_D, scene, kin)
    assert not check.ok and check.body_clearance < -5e-3
    assert f'between samples {j} and {j + 1}' in check.reason
    assert np.all(check.body_clearances > 1e-3)   # per sample: clear


def test_segment_rows_keep_the_links_out_between_the_samples(kin):
    scene, y_D, var_D, _ = _segment_cut(kin)
    weights = RewardWeights.initial(('cup',))
    samples_only = adapt(y_D, var_D, scene, weights, kin, AdaptationConfig(segment_rows=False))
    assert not samples_only.success and 'between samples' in samples_only.reason
    result = adapt(y_D, var_D, scene, weights, kin)
    assert result.success, result.reason
    assert result.body_clearance > 0.0   # along the chords (verify's dense check)


def test_adapted_plans_start_and_end_at_rest(bowl_task, kin):
    from coadapt_ros.adaptation.problem import step_envelope

    scene, y_D, var_D = bowl_task
    config = AdaptationConfig()
    result = adapt(y_D, var_D, scene, _weights((0.0, 10.0, 0.0, 0.0)), kin, config)
    assert result.success, result.reason
    times = np.linspace(0.0, config.duration, y_D.shape[0])
    allowed = step_envelope(times, kin.velocity_limits, config.end_ramp)
    dt = times[1]
    # from rest at a = v / end_ramp: a dt^2 / 2 in the first segment, likewise the last
    np.testing.assert_allclose(allowed[[0, -1]], kin.velocity_limits * dt ** 2
                               / (2 * config.end_ramp) * np.ones((2, 1)))
    np.testing.assert_allclose(allowed[y_D.shape[0] // 2], kin.velocity_limits * dt)
    steps = np.abs(np.diff(result.trajectory, axis=0))
    assert np.all(steps <= allowed + config.limit_tol)
    # a plan that leaves the start at 0.9 of the velocity limits is refused
    jump = result.trajectory.copy()
    jump[1] = jump[0] + 0.9 * kin.velocity_limits * dt
    check = verify(jump, y_D, scene, kin, config)
    assert not check.ok and 'end_ramp' in check.reason
    assert check.velocity_violation > 0.5 * kin.velocity_limits.min() * dt


# ---------------------------------------------------------------------- guide, QP solvers
def test_sample_bounds_keep_the_goal_within_velocity_reach(bowl_task, kin):
    """Each sample's bounds are the joint limits cut to the goal's reach at full speed."""
    from coadapt_ros.adaptation.problem import Problem

    scene, y_D, var_D = bowl_task
    problem = Problem(y_D, var_D, scene, _weights(), kin, AdaptationConfig())
    reach = np.cumsum(problem.max_steps[:0:-1], axis=0)[::-1]        # (T-1, 7)
    expected_lower = np.maximum(kin.lower, problem.goal - reach)
    np.testing.assert_allclose(problem.sample_lower[:-1], expected_lower, atol=2e-9)
    np.testing.assert_allclose(problem.sample_upper[:-1],
                               np.minimum(kin.upper, problem.goal + reach), atol=2e-9)
    np.testing.assert_array_equal(problem.sample_lower[-1], kin.lower)
    # the last segments may move a joint only what the ramp to rest allows
    dt = 10.0 / (SAMPLES - 1)
    np.testing.assert_allclose(reach[-1], kin.velocity_limits * dt ** 2 / (2 * 0.5))
    # a sample far from the goal late in the plan is moved back within reach
    far = problem.goal + 1.0
    t = SAMPLES - 3
    guess = problem.guess_next(far, t)
    assert np.all(guess <= problem.sample_upper[t] + 1e-12)
    no_limits = Problem(y_D, var_D, scene, _weights(), kin,
                        AdaptationConfig(velocity_limits=False))
    np.testing.assert_array_equal(no_limits.sample_upper, np.tile(kin.upper, (SAMPLES, 1)))


def test_tail_cost_is_the_guide_model_and_its_gradient(bowl_task, kin):
    """The cost-to-go model is zero on the guide, with the guide's smoothness slope."""
    from coadapt_ros.adaptation.problem import Problem

    scene, y_D, var_D = bowl_task
    guide = y_D + 0.01 * np.sin(np.linspace(0.0, np.pi, SAMPLES))[:, None]
    config = AdaptationConfig(guide_weight=50.0)
    problem = Problem(y_D, var_D, scene, _weights(), kin, config, guide)
    t = 40
    value, grad = problem.tail_cost(t, guide[t])
    assert value == 0.0
    np.testing.assert_allclose(grad, -2.0 * problem.w_C * (guide[t + 1] - guide[t]))
    y = guide[t] + np.linspace(-0.02, 0.03, 7)
    value, grad = problem.tail_cost(t, y)
    numeric = np.array([(problem.tail_cost(t, y + h)[0] - problem.tail_cost(t, y - h)[0]) / 2e-6
                        for h in 1e-6 * np.eye(7)])
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)
    dev = y - guide[t]
    assert value == pytest.approx(grad @ dev - 50.0 * dev @ dev)   # quadratic, curvature 50
    np.testing.assert_allclose(problem.initial_guess()[1:3], guide[1:3], atol=1e-12)
    with pytest.raises(ValueError, match='guide must be a finite array of shape'):
        Problem(y_D, var_D, scene, _weights(), kin, config, guide[:-1])


def test_guided_mpc_passes_the_wrist_object_as_the_whole_optimum_does(bowl_task, kin):
    """With the coarse guide the windows pass the object on the whole plan's side.

    Unguided, a window meets the object only when it enters its 11 samples and drags the
    forearm along it: a verified plan several times costlier than the whole-trajectory
    optimum. Guided, the receding horizon itself (no fallback) ends within 2% of it.
    """
    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    weights = RewardWeights.initial(('cup',))
    optimum = adapt(y_D, var_D, scene, weights, kin, AdaptationConfig(mode='whole'))
    guided = adapt(y_D, var_D, scene, weights, kin)
    unguided = adapt(y_D, var_D, scene, weights, kin,
                     AdaptationConfig(guide_samples=0, whole_fallback=False))
    assert optimum.success and guided.success
    assert guided.mode == 'mpc'
    assert set(guided.stage_times) == {'guide', 'mpc'}
    assert set(unguided.stage_times) == {'mpc'}
    assert guided.reward >= optimum.reward - 0.02 * abs(optimum.reward)
    assert not unguided.success or unguided.reward < optimum.reward - 0.1 * abs(optimum.reward)
    assert guided.body_clearance >= -1e-3


def _window_qp(kin, bowl_task, mode, L=11, first=50):
    """Return (problem, qp) of a whole-arm window QP assembled where the wrist meets a cup."""
    from coadapt_ros.adaptation.iterate import linearise
    from coadapt_ros.adaptation.problem import Problem
    from coadapt_ros.adaptation.qp import WindowQP

    scene, y_D, var_D = _wrist_case(kin, bowl_task)
    config = AdaptationConfig(mode=mode, window_qp_solver='daqp')
    problem = Problem(y_D, var_D, scene, RewardWeights.initial(('cup',)), kin, config)
    terminal = first + L == SAMPLES
    lin = linearise(problem, first, y_D[first - 1], y_D[first:first + L],
                    None if terminal else first + L)
    qp = WindowQP(problem, L, terminal, body=True)
    qp.assemble(lin, 0.2, 100.0)
    return problem, qp


def test_daqp_and_the_active_set_rounds_give_osqps_window_solution(bowl_task, kin):
    """DAQP, in place of the active-set rounds, solves a window QP to OSQP's solution.

    Where it declines (a slack pays: the hard QP has no solution in the trust region),
    OSQP's solution does use a slack.
    """
    from coadapt_ros.adaptation.qp_solvers import ActiveSetRounds, DAQPSolver, OSQPSolver

    solved = 0
    for first in (35, 40, 45, 50, 55, 60, SAMPLES - 11):
        _, qp = _window_qp(kin, bowl_task, 'mpc', first=first)
        assert isinstance(qp.solvers[0], DAQPSolver)
        dual = qp.solvers[0].solve(None)
        rounds = ActiveSetRounds(qp).solve(None, 60)
        reference = OSQPSolver(qp).solve(None)
        assert reference.step is not None
        if dual is None:
            assert reference.x[qp.n_y:qp.n_y + qp.n_s].max() > 1e-6
            continue
        solved += 1
        assert dual.value == pytest.approx(reference.value, rel=1e-4, abs=1e-8)
        np.testing.assert_allclose(dual.step, reference.step, atol=1e-4)
        if rounds is not None:
            np.testing.assert_allclose(dual.step, rounds.step, atol=1e-7)
            np.testing.assert_allclose(dual.duals, rounds.duals, atol=1e-5)
    assert solved >= 3


def test_clarabel_gives_osqps_whole_trajectory_solution_and_duals(bowl_task, kin):
    """Clarabel on the whole trajectory's QP: OSQP's step, and multipliers in its signs."""
    from coadapt_ros.adaptation.qp_solvers import ClarabelSolver, OSQPSolver

    _, qp = _window_qp(kin, bowl_task, 'whole', L=SAMPLES - 1, first=1)
    assert isinstance(qp.solvers[0], ClarabelSolver) and len(qp.solvers) == 1
    interior = qp.solvers[0].solve(None)
    reference = OSQPSolver(qp)
    reference._setup()
    reference.solver.update_settings(eps_abs=1e-9, eps_rel=1e-9, max_iter=200000)
    admm = reference.solve(None)
    assert interior.step is not None and admm.step is not None
    assert interior.value == pytest.approx(admm.value, rel=1e-5, abs=1e-7)
    np.testing.assert_allclose(interior.step, admm.step, atol=1e-4)
    active = abs(admm.duals) > 1e-3 * abs(admm.duals).max()
    assert active.any()
    np.testing.assert_array_equal(np.sign(interior.duals[active]), np.sign(admm.duals[active]))
    np.testing.assert_allclose(interior.duals, admm.duals, atol=1e-3 * abs(admm.duals).max())


@pytest.mark.parametrize('kwargs, message', [
    ({'guide_samples': 1}, 'guide_samples must be 0'),
    ({'guide_samples': -2}, 'guide_samples must be an integer'),
    ({'guide_weight': 0.0}, 'guide_weight must be a positive'),
    ({'whole_qp_solver': 'ipopt'}, 'whole_qp_solver must be one of'),
    ({'window_qp_solver': 'qpoases'}, 'window_qp_solver must be one of'),
])
def test_config_rejects_bad_guide_and_qp_solver_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AdaptationConfig(**kwargs)
