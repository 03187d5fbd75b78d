"""Verification with exact FK: :func:`verify`, :func:`body_check` and :func:`endpoint_problems`.

Every result of :func:`~coadapt_ros.adaptation.adapt` passes :func:`verify` before it is called
a success; :func:`endpoint_problems` names the start and goal problems that leave no feasible
trajectory at all.
"""

from dataclasses import dataclass

import numpy as np

from coadapt_ros.adaptation.config import AdaptationConfig
from coadapt_ros.adaptation.problem import step_envelope
from coadapt_ros.rewards import check_models, check_trajectory
from coadapt_ros.scene import endpoint_problems as tool_endpoint_problems
from coadapt_ros.util.validation import finite_rows


@dataclass(frozen=True)
class BodyCheck:
    """Whole-arm check of a trajectory (see :func:`body_check`).

    Attributes
    ----------
    clearances : ndarray, shape (T, K)
        Min over the collision spheres of ``||c_s - O_k|| - r_s - body_k`` (m) at the samples.
    clearance : float
        The minimum along the whole trajectory, the chords between the samples included (inf
        without obstacles or spheres).
    table_clearances : ndarray, shape (T,)
        The lowest sphere bottom above the table surface (m; inf without spheres), at the
        samples.
    table_clearance : float
        The minimum along the whole trajectory, chords included.
    problems : list of str
        One per object entered, and one for the table.
    """

    clearances: np.ndarray
    clearance: float
    table_clearances: np.ndarray
    table_clearance: float
    problems: list


@dataclass(frozen=True)
class Verification:
    """Exact-FK check of a trajectory (see :func:`verify`)."""

    ok: bool
    reason: str
    min_clearance: np.ndarray   # (K,) min ||E(y) - O_k|| - d_k (m), chords included
    clearance: np.ndarray       # (T, K) ||E(y(t)) - O_k|| - d_k (m)
    table_clearance: float      # min tool height above the table (m), chords included
    terminal_error: float       # max |y(T-1) - y_D(T-1)| (rad)
    limit_violation: float      # largest excursion beyond the joint limits (rad)
    velocity_violation: float   # largest excess over the velocity limit per sample (rad)
    body_clearance: float = np.inf        # min over spheres, objects, chords (m): body_check
    body_table_clearance: float = np.inf  # min over spheres, chords of the gap to the table
    body_clearances: np.ndarray = None    # (T, K) min over spheres of ||c_s - O_k|| - r_s - b_k


def chord_points(positions, max_step=0.005):
    """Return points along the joint-space chords between samples, at most max_step apart.

    Parameters
    ----------
    positions : ndarray, shape (N, n)
    max_step : float
        Largest joint change (rad) between two returned points.

    Returns
    -------
    dense : ndarray, shape (M, n)
        The linear interpolation (what sim_node and a trajectory controller without
        velocities execute), every sample included, M >= N.
    segment : ndarray of int, shape (M,)
        The segment ``(t, t + 1)`` of each point (N - 1 for the last sample).
    within : ndarray, shape (M,)
        The point's fraction along its segment (0: the sample t itself).
    """
    positions = np.asarray(positions, dtype=float)
    if positions.shape[0] < 2:
        return positions.copy(), np.zeros(positions.shape[0], dtype=int), np.zeros(
            positions.shape[0])
    steps = np.max(np.abs(np.diff(positions, axis=0)), axis=1)
    pieces = np.maximum(1, np.ceil(steps / max_step)).astype(int)
    # j / n + i for j = 0 .. n - 1 of each segment i (n = pieces[i]), then the last sample
    owner = np.repeat(np.arange(pieces.size), pieces)
    first = np.cumsum(pieces) - pieces
    fractions = np.empty(owner.size + 1)
    fractions[:-1] = (np.arange(owner.size) - first[owner]) / pieces[owner] + owner
    fractions[-1] = len(pieces)
    index = np.minimum(fractions.astype(int), len(pieces) - 1)
    within = fractions - index
    dense = positions[index] + within[:, None] * (positions[index + 1] - positions[index])
    segment = np.where(within >= 1.0, index + 1, index)
    return dense, segment, np.where(within >= 1.0, 0.0, within)


def interpolated(times, positions, max_step=0.005):
    """Return the trajectory a controller follows between the points, sampled densely.

    Parameters
    ----------
    times : ndarray, shape (N,)
    positions : ndarray, shape (N, 7)
    max_step : float
        Largest joint change (rad) between two returned samples.

    Returns
    -------
    times : ndarray, shape (M,)
    positions : ndarray, shape (M, 7)
        Linear interpolation in joint space (see :func:`chord_points`), M >= N.
    """
    times = np.asarray(times, dtype=float)
    dense, segment, within = chord_points(positions, max_step)
    after = np.minimum(segment + 1, times.size - 1)
    return times[segment] + within * (times[after] - times[segment]), dense


def _checked(scene, kin, config):
    """Return ``config`` (the default if None) after checking the scene and kinematics."""
    check_models(scene, kin)
    config = AdaptationConfig() if config is None else config
    if not isinstance(config, AdaptationConfig):
        raise ValueError(f'config must be an AdaptationConfig, got {type(config).__name__}')
    return config


def _where(segment, within):
    """Return 'sample t' or 'between samples t and t + 1 (fraction f)' of a chord point."""
    if within == 0.0:
        return f'sample {segment}'
    return f'between samples {segment} and {segment + 1} (at {within:.2f} of the segment)'


def verify(trajectory, y_D, scene, kin, config=None, times=None):
    """Check a trajectory with exact FK against every constraint of the adaptation problem.

    Parameters
    ----------
    trajectory, y_D : array_like, shape (T, 7)
    scene : Scene
    kin : ArmKinematics
    config : AdaptationConfig, optional
        Tolerances, velocity limits and duration; ``check_step``: the tool and (whole arm)
        body clearances are checked along the chords between the samples too, at points at
        most ``check_step`` rad apart per joint (what a controller executes).
    times : array_like, shape (T,), optional
        The times (s) the trajectory will actually be executed at. When given, the velocity
        limits are checked segment by segment on these times (whatever
        ``config.velocity_limits``, ``config.duration`` and ``config.end_ramp`` say), so
        unevenly spaced times cannot hide a fast segment; they must be finite and strictly
        increasing. Without them, the velocity limits with the end ramp on the plan's own
        grid (``duration``).

    Returns
    -------
    Verification
    """
    config = _checked(scene, kin, config)
    y = check_trajectory(trajectory, 'trajectory')
    y_D = check_trajectory(y_D, 'y_D', y.shape[0])
    steps = _segment_times(times, y.shape[0]) if times is not None else None
    dense, segment, within = chord_points(y, config.check_step)
    at_sample = within == 0.0
    tool_dense, centres = kin.fk_and_spheres(dense)   # one chain pass for both checks
    centers, radii = scene.obstacle_arrays()
    dense_clearance = (np.linalg.norm(tool_dense[:, None, :] - centers[None], axis=2)
                       - radii[None])                                  # (M, K)
    clearance = dense_clearance[at_sample]
    min_clearance = (dense_clearance.min(axis=0) if dense_clearance.size
                     else np.zeros(0))
    heights = tool_dense[:, 2] - scene.table.surface_height
    table = float(np.min(heights))
    terminal = float(np.max(np.abs(y[-1] - y_D[-1])))
    limit = float(max(np.max(kin.lower - y), np.max(y - kin.upper), 0.0))
    velocity = 0.0
    allowed = None
    if steps is not None:  # the real times: one allowance per segment (the end ramp is a
        # bound of the plan on its own sample grid: densely interpolated times would break it)
        allowed = config.velocity_scale * kin.velocity_limits * steps[:, None]
    elif config.velocity_limits:
        allowed = step_envelope(np.linspace(0.0, config.duration, y.shape[0]),
                                config.velocity_scale * kin.velocity_limits, config.end_ramp)
    if allowed is not None:   # the velocity limits, lower near the ends (end_ramp)
        velocity = float(max(np.max(np.abs(np.diff(y, axis=0)) - allowed, initial=0.0), 0.0))
    problems = []
    if np.any(np.abs(y[0] - y_D[0]) > 1e-12):
        problems.append('the trajectory does not start at y_D(0)')
    for k in np.flatnonzero(min_clearance < -config.clearance_tol):
        i = int(np.argmin(dense_clearance[:, k]))
        problems.append(f'obstacle {k} ({scene.obstacles[k].kind}) penetrated by '
                        f'{-min_clearance[k] * 1e3:.1f} mm at '
                        f'{_where(segment[i], within[i])}')
    if table < -config.clearance_tol:
        i = int(np.argmin(heights))
        problems.append(f'tool {-table * 1e3:.1f} mm below the table surface at '
                        f'{_where(segment[i], within[i])}')
    if terminal > config.terminal_tol:
        problems.append(f'final sample {terminal:.2e} rad from the goal y_D(T)')
    if limit > config.limit_tol:
        problems.append(f'joint limits exceeded by {limit:.2e} rad')
    if velocity > config.limit_tol and steps is not None:
        excess = np.abs(np.diff(y, axis=0)) / allowed
        worst, joint = np.unravel_index(int(np.argmax(excess)), excess.shape)
        speed = abs(y[worst + 1, joint] - y[worst, joint]) / steps[worst]
        problems.append(f'velocity limits exceeded on the times sent: segment {worst} '
                        f'({steps[worst]:.4f} s) moves {kin.joint_names[joint]} at '
                        f'{speed / kin.velocity_limits[joint]:.2f}x its limit')
    elif velocity > config.limit_tol:
        problems.append(f'velocity limits exceeded by {velocity:.2e} rad per sample (with '
                        f'end_ramp {config.end_ramp} s from and to rest)')
    body = _body_check(y.shape[0], dense, segment, within, centres, scene, kin, config)
    if config.whole_arm:
        problems += body.problems
    return Verification(not problems, '; '.join(problems), min_clearance, clearance, table,
                        terminal, limit, velocity, body.clearance, body.table_clearance,
                        body.clearances)


def body_check(trajectory, scene, kin, config=None):
    """Check every collision sphere of the arm with exact FK: out of the bodies, above the table.

    Parameters
    ----------
    trajectory : array_like, shape (T, 7)
    scene : Scene
    kin : ArmKinematics
    config : AdaptationConfig, optional
        ``clearance_tol`` (m) is the tolerance; the chords between the samples are checked
        at points at most ``check_step`` rad apart per joint (:func:`chord_points`).

    Returns
    -------
    BodyCheck
    """
    config = _checked(scene, kin, config)
    y = finite_rows(trajectory, kin.n_joints, 'trajectory')   # one sample (an end) is enough
    dense, segment, within = chord_points(y, config.check_step)
    centres, _ = kin.collision_spheres(dense)                          # (M, S, 3)
    return _body_check(y.shape[0], dense, segment, within, centres, scene, kin, config)


def _body_check(T, dense, segment, within, centres, scene, kin, config):
    """Return the :class:`BodyCheck` of a trajectory of T samples from its chord points.

    ``dense``, ``segment``, ``within`` as :func:`chord_points` returns them, ``centres``
    (M, S, 3) the collision spheres at the M points.
    """
    at_sample = within == 0.0
    radii = kin.sphere_radii
    objects, _ = scene.obstacle_arrays()
    bodies = scene.body_radii()
    gaps = (np.linalg.norm(centres[:, None, :, :] - objects[None, :, None, :], axis=3)
            - radii - bodies[:, None])                                 # (T, K, S)
    problems = []
    clearances = np.full((T, len(bodies)), np.inf)
    clearance = np.inf
    if radii.size and bodies.size:
        dense_clearances = gaps.min(axis=2)                            # (M, K)
        clearances = dense_clearances[at_sample]
        clearance = float(dense_clearances.min())
        for k in np.flatnonzero(dense_clearances.min(axis=0) < -config.clearance_tol):
            i, sphere = np.unravel_index(np.argmin(gaps[:, k]), gaps[:, k].shape)
            problems.append(f'link {kin.sphere_links[sphere]} enters the body of obstacle {k} '
                            f'({scene.obstacles[k].kind}, body radius '
                            f'{scene.obstacles[k].body_radius:.3f} m) by '
                            f'{-gaps[i, k, sphere] * 1e3:.1f} mm at '
                            f'{_where(segment[i], within[i])}')
    heights = centres[..., 2] - radii - scene.table.surface_height       # (M, S)
    table_clearances = (heights[at_sample].min(axis=1) if radii.size
                        else np.full(T, np.inf))
    table = float(heights.min()) if heights.size else np.inf
    if table < -config.clearance_tol:
        i, sphere = np.unravel_index(np.argmin(heights), heights.shape)
        problems.append(f'link {kin.sphere_links[sphere]} {-table * 1e3:.1f} mm below the '
                        f'table surface at {_where(segment[i], within[i])}')
    return BodyCheck(clearances=clearances, clearance=clearance,
                     table_clearances=table_clearances, table_clearance=table,
                     problems=problems)


def _segment_times(times, n_points):
    """Return the segment durations (T-1,) of ``times`` (T,), or raise ValueError."""
    times = np.asarray(times, dtype=float).reshape(-1)
    if times.shape != (n_points,):
        raise ValueError(f'times must have {n_points} entries (one per sample), got '
                         f'{times.shape[0]}')
    if not np.all(np.isfinite(times)):
        raise ValueError('times must be finite')
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        raise ValueError(f'times must increase strictly (segment {int(np.argmin(steps))} '
                         f'lasts {float(np.min(steps)):.3g} s)')
    return steps


def endpoint_problems(y_D, scene, kin, config=None):
    """Return the reasons why no feasible trajectory can exist: the start or goal is infeasible.

    Parameters
    ----------
    y_D : array_like, shape (T, 7)
        The imitation; its first and last samples are the start and the goal.
    scene : Scene
    kin : ArmKinematics
    config : AdaptationConfig, optional
        Tolerances and margins (``limit_tol``, ``clearance_tol``, ``table_margin``,
        ``whole_arm``, ``body_table_margin``).

    Returns
    -------
    list of str
        One sentence per problem (joint limits, the tool inside an obstacle's d_k or below
        the table or its margin, with ``whole_arm`` a link in a body or too low); empty when
        both ends are feasible.
    """
    config = _checked(scene, kin, config)
    y_D = check_trajectory(y_D, 'y_D')
    problems = []
    points = {'start y_D(0)': y_D[0], 'goal y_D(T)': y_D[-1]}
    for name, q in points.items():
        if not kin.within_limits(q, tol=config.limit_tol):
            problems.append(f'{name} is outside the joint limits')
        problems += tool_endpoint_problems({name: kin.fk(q)}, scene.obstacles, scene.table,
                                           config.clearance_tol, config.table_margin)
        if config.whole_arm:
            body = body_check(q[None], scene, kin, config)
            problems += [f'{name}: {text.replace(" at sample 0", "")}'
                         for text in body.problems]
            lowest = body.table_clearance
            if -config.clearance_tol <= lowest < config.body_table_margin - config.clearance_tol:
                problems.append(f'{name} puts a link {lowest * 1e3:.1f} mm above the table, '
                                f'less than the body table margin '
                                f'{config.body_table_margin * 1e3:.1f} mm '
                                '(AdaptationConfig.body_table_margin)')
    return problems
