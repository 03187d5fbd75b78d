"""The co-active update (paper Section IV-C, Algorithm 1): the paper's rule and the checked one.

After the robot ran an adapted trajectory ``y`` the user may give a better, possibly still
sub-optimal, trajectory ``ybar``. Algorithm 1 moves the reward weights towards the features of
the feedback::

    w <- Proj_C( w + alpha_i (phi(ybar) - phi(y)) ),      alpha_i = 1 / sqrt(i)

``phi`` is exactly :func:`coadapt_ros.rewards.features`, the function the adaptation maximises
(``f = w . phi``), so learner and optimiser never disagree on what a weight means; the
projection onto the box C is a clip (``RewardWeights.project``). The paper writes ``for i = 0
to T_l`` and ``alpha = 1/sqrt(i)``, which divides by zero at the first feedback: iterations are
counted from 1 here, per key of the store (:mod:`coadapt_ros.learning.store`).
"""

import dataclasses
import math
import os

import numpy as np

from coadapt_ros import rewards
from coadapt_ros.util.jsonable import to_plain
from coadapt_ros.learning.feedback import (align_feedback, as_trajectory, learning_error,
                                           prepare_feedback)
from coadapt_ros.learning.store import is_count, kinds_of
from coadapt_ros.util.validation import finite_float

LEARNING_RULES = ('checked', 'paper')
#: Units of the checked rule's posture step: the reward's curvature (:func:`posture_step`) or
#: the posture group's size like every other group (:func:`scaled_step`).
POSTURE_UNITS = ('curvature', 'group')
#: The checked rule's step lengths, tried in this order (units of its scaled step).
STEP_LENGTHS = (1.0, 0.5, 0.25)
#: The checked rule's largest step of one weight, a share of its box width (at alpha = 1).
ETA = 0.5
#: Weights the checked rule leaves as they are: w_D. Lowering the imitation weights (the
#: paper's sign for a correction further from the imitation) amplifies every other term in
#: every situation, the posture and obstacle terms above all; w_P says where the person holds
#: the arm without it (held-out figures: docs/learning.md).
FROZEN = ('w_D',)
#: A large posture offset (rad): the checked rule moves w_P fully for an offset this large.
POSTURE_UNIT = 1.0
#: Names of the components of ``RewardWeights.vector`` for the reports.
JOINT_NAMES = ('s0', 's1', 'e0', 'e1', 'w0', 'w1', 'w2')
OBSTACLE_NAMES = ('distance', 'dev_x', 'dev_y', 'dev_z')


def learning_rate(iteration):
    """Return the paper's learning rate ``alpha_i = 1 / sqrt(i)``, iterations counted from 1.

    Parameters
    ----------
    iteration : int
        Feedback iteration of one key, 1 for its first feedback.

    Returns
    -------
    float
    """
    if not is_count(iteration) or iteration < 1:
        raise ValueError(f'feedback iterations are counted from 1, got {iteration!r}')
    return 1.0 / math.sqrt(int(iteration))


def coactive_step(weights, phi_feedback, phi_adapted, base_alpha, obstacle_alpha):
    """Return the weights after the paper's Algorithm 1 step, before the projection onto C.

    Parameters
    ----------
    weights : RewardWeights
        Current weights ``w``.
    phi_feedback, phi_adapted : RewardWeights
        Features ``phi(ybar)`` and ``phi(y)`` (same obstacle kinds as ``weights``).
    base_alpha : float
        Learning rate of every weight but the obstacle blocks (the manipulated object's key).
    obstacle_alpha : dict
        Obstacle kind -> learning rate of that kind's ``w_O``.

    Returns
    -------
    RewardWeights
        ``w + alpha (phi(ybar) - phi(y))`` per part of the paper's features (not projected;
        may lie outside C); the posture weights ``w_P``, beyond the paper, are kept.
    """
    kinds = kinds_of(weights)
    if kinds_of(phi_feedback) != kinds or kinds_of(phi_adapted) != kinds:
        raise ValueError(f'features and weights name different obstacle kinds: weights '
                         f'{kinds}, features {kinds_of(phi_feedback)} and '
                         f'{kinds_of(phi_adapted)}')
    if set(obstacle_alpha) != set(kinds):
        raise ValueError(f'need one learning rate per obstacle kind {kinds}, got '
                         f'{sorted(obstacle_alpha)}')
    alpha = alpha_vector(kinds, base_alpha, obstacle_alpha)
    step = phi_feedback.vector(kinds) - phi_adapted.vector(kinds)
    step[feature_groups(kinds)[-1]] = 0.0   # the paper has no posture features
    return type(weights).from_vector(weights.vector(kinds) + alpha * step, kinds)


def scaled_step(phi_feedback, phi_adapted, kinds, n_steps, eta=ETA):
    """Return the checked rule's step direction: the paper's, each feature group in its units.

    Per group g of features of one kind (:func:`feature_groups`: w_D, w_C, each obstacle
    block, w_B, w_S, w_P), ``s_j = eta (u_j - l_j) (phi_j(ybar) - phi_j(y)) / n_g`` with
    ``n_g = max_{k in g} (|phi_k(ybar)| + |phi_k(y)|)``: the feature differences relative to
    the group's size (so within [-1, 1], the group's direction kept), times ``eta`` of the box
    width. Each weight moves in the sign of its feature difference, as in the paper, by an
    amount independent of the feature's unit (rad^2, m, m^2) and of the number of samples T,
    and smaller as the robot's trajectory comes closer to the feedback. The posture group's
    ``n_g`` is at least that of a posture offset of :data:`POSTURE_UNIT` rad (``sum_t b(t)``
    times it), so a small offset (one that a path around an obstacle brings) moves ``w_P``
    little, a person's held posture fully; the other features have no such floor (they are
    not zero on the imitation's posture as ``phi_P`` is). The default checked rule takes the
    posture part from :func:`posture_step` instead (``posture_units='curvature'``).

    Parameters
    ----------
    phi_feedback, phi_adapted : RewardWeights
        Features of ``ybar`` and ``y``.
    kinds : sequence of str
    n_steps : int
        Samples T of the trajectories (the posture bumps' sum).
    eta : float

    Returns
    -------
    numpy.ndarray, shape (RewardWeights.size(kinds),)
    """
    good, bad = phi_feedback.vector(kinds), phi_adapted.vector(kinds)
    size = np.abs(good) + np.abs(bad)
    norm = np.zeros_like(size)
    for group in feature_groups(kinds):
        norm[group] = size[group].max()
    posture = feature_groups(kinds)[-1]
    unit = POSTURE_UNIT * rewards.posture_basis(n_steps).sum(axis=0)        # (bumps,)
    norm[posture] = np.maximum(norm[posture], np.tile(unit, rewards.N_JOINTS))
    relative = np.divide(good - bad, norm, out=np.zeros_like(size), where=norm > 0.0)
    width = rewards.RewardWeights.upper_bounds(kinds) - rewards.RewardWeights.lower_bounds(kinds)
    return eta * width * relative


def posture_step(phi_feedback, phi_adapted, w_D, var_D):
    """Return the change of ``w_P`` that carries the robot's posture features to the feedback's.

    Per sample, the imitation term ``-w_D,j s_j(t) (y_j - y_D,j)^2`` (``s_j = exp(-sigma_j^2)``)
    and the posture term are together largest at ``y_j = y_D,j + B w_P,j / (2 w_D,j)``
    (``B`` the bumps, :func:`~coadapt_ros.rewards.posture_basis`), where ``phi_P,j = G_j
    w_P,j / (2 w_D,j)`` with ``G_j = B' S_j B``. So ``dw_P,j = 2 w_D,j G_j^-1 (phi_P,j(ybar) -
    phi_P,j(y))`` moves the robot's posture features onto the feedback's: the paper's
    direction divided by the reward's curvature in it. The smoothness and scene terms mostly
    make the response smaller; the checked step length guards against what overshoots.

    Parameters
    ----------
    phi_feedback, phi_adapted : RewardWeights
        Features of ``ybar`` and ``y``.
    w_D : array_like, shape (7,)
        Imitation weights of the adaptation.
    var_D : array_like, shape (T, 7)
        Imitation variance.

    Returns
    -------
    numpy.ndarray, shape (7 M,)
        Joint-major, like ``RewardWeights.w_P``.
    """
    scale = rewards.imitation_scale(var_D)                                  # (T, 7)
    basis = rewards.posture_basis(np.shape(var_D)[0])                       # (T, M)
    bumps = basis.shape[1]
    diff = (np.asarray(phi_feedback.w_P) - np.asarray(phi_adapted.w_P)).reshape(
        rewards.N_JOINTS, bumps)
    out = np.zeros_like(diff)
    if basis.shape[0] < 3:
        return out.reshape(-1)   # no sample between the ends to hold a posture at
    for joint in range(rewards.N_JOINTS):
        gram = basis.T @ (basis * scale[:, joint:joint + 1])                # (M, M)
        out[joint] = 2.0 * float(w_D[joint]) * np.linalg.solve(gram, diff[joint])
    return out.reshape(-1)


def feature_groups(kinds):
    """Return the slices of ``RewardWeights.vector(kinds)`` that hold features of one kind.

    w_D (7), w_C, one obstacle block (4) per kind, w_B, w_S and w_P (7 per bump).
    """
    start = rewards.N_JOINTS + 1
    groups = [slice(0, rewards.N_JOINTS), slice(rewards.N_JOINTS, start)]
    for _ in kinds:
        groups.append(slice(start, start + rewards.OBSTACLE_FEATURES))
        start += rewards.OBSTACLE_FEATURES
    groups += [slice(start, start + 1), slice(start + 1, start + 2),
               slice(start + 2, start + 2 + rewards.POSTURE_FEATURES)]
    return groups


def alpha_vector(kinds, base_alpha, obstacle_alpha):
    """Return the per-component learning rate laid out like ``RewardWeights.vector(kinds)``."""
    alpha = np.full(rewards.RewardWeights.size(kinds), float(base_alpha))
    start = rewards.N_JOINTS + 1
    for index, kind in enumerate(kinds):
        block = slice(start + rewards.OBSTACLE_FEATURES * index,
                      start + rewards.OBSTACLE_FEATURES * (index + 1))
        alpha[block] = float(obstacle_alpha[kind])
    return alpha


def component_names(kinds):
    """Return the names of the components of ``RewardWeights.vector(kinds)``.

    ``w_D[s0]`` ... ``w_D[w2]``, ``w_C``, ``w_O[kind].distance`` ... ``.dev_z`` per kind,
    ``w_B``, ``w_S``, then ``w_P[s0]`` ... (``w_P[s0.m]`` with several bumps per joint).
    """
    names = [f'w_D[{joint}]' for joint in JOINT_NAMES] + ['w_C']
    names += [f'w_O[{kind}].{part}' for kind in kinds for part in OBSTACLE_NAMES]
    bumps = rewards.POSTURE_BUMPS
    names += ['w_B', 'w_S']
    return names + [f'w_P[{joint}]' if bumps == 1 else f'w_P[{joint}.{m}]'
                    for joint in JOINT_NAMES for m in range(bumps)]


@dataclasses.dataclass(frozen=True)
class UpdateReport:
    """What one co-active update did (JSON-able through :meth:`to_dict`).

    Attributes
    ----------
    manipulated : str
        Kind of the manipulated object (key of the base weights).
    obstacle_kinds : tuple of str
        Obstacle kinds of the scene (keys of the obstacle weights that were updated).
    iteration : dict
        Feedback iteration used per key, counted from 1: ``{'base': i, 'obstacles': {kind:
        i}}`` (``'base'``: every weight but the obstacle blocks).
    alpha : dict
        Learning rate ``1/sqrt(iteration)`` per key, laid out like ``iteration``.
    feature_difference : RewardWeights
        ``phi(ybar) - phi(y)`` in the weights' layout.
    error : float
        Learning error ``(1/T) sum ||ybar - y||^2`` of this feedback (rad^2).
    old_weights, new_weights : RewardWeights
        Weights before and after (projected onto C).
    clipped : int
        Number of weight components the projection onto C changed.
    rule : str
        Learning rule used.
    error_after : float or None
        e of the feedback against the trajectory adapted under ``new_weights`` (the robot's
        next move); None for the paper's rule, which does not re-adapt.
    step : dict
        ``{'length': c}``: the kept step length of the checked rule (0: the weights stayed);
        ``{'all': 1.0}`` for the paper's rule.
    accepted : bool
        Whether the weights changed.
    adaptations : int
        Adaptations the update ran (0 for the paper's rule).
    trials : tuple of dict
        Every trial of the checked rule: ``length``, ``error`` (None when its adaptation
        failed) and the adaptation ``status``.
    """

    manipulated: str
    obstacle_kinds: tuple
    iteration: dict
    alpha: dict
    feature_difference: object
    error: float
    old_weights: object
    new_weights: object
    clipped: int
    rule: str
    error_after: object = None
    step: dict = dataclasses.field(default_factory=lambda: {'all': 1.0})
    accepted: bool = True
    adaptations: int = 0
    trials: tuple = ()

    @property
    def error_before(self):
        """Return e of the feedback against the trajectory the robot ran (= ``error``)."""
        return self.error

    def to_dict(self):
        """Return the report as plain JSON-able types."""
        return {
            'manipulated': self.manipulated, 'obstacle_kinds': list(self.obstacle_kinds),
            'iteration': to_plain(self.iteration), 'alpha': to_plain(self.alpha),
            'feature_difference': self.feature_difference.to_dict(), 'error': self.error,
            'old_weights': self.old_weights.to_dict(),
            'new_weights': self.new_weights.to_dict(), 'clipped': self.clipped,
            'rule': self.rule, 'error_before': self.error, 'error_after': self.error_after,
            'step': to_plain(self.step), 'accepted': self.accepted,
            'adaptations': self.adaptations, 'trials': to_plain(list(self.trials))}


class CoactiveLearner:
    """Algorithm 1 of the paper on top of a :class:`~coadapt_ros.learning.WeightStore`.

    The checked rule (``rule='checked'``, the default) takes the paper's direction with each
    feature in its own units, and measures how far to go on the robot's own next move::

        s_j = alpha_i * eta * width_j * (phi_j(ybar) - phi_j(y)) / n_g,
              n_g = max over j's feature group of |phi_k(ybar)| + |phi_k(y)|   (w_D: s_j = 0)
        s_P = alpha_i * 2 w_D,j G_j^-1 (phi_P,j(ybar) - phi_P,j(y)),   G_j = B' S_j B
              (the posture weights in the reward's curvature: posture_step)
        for c in (1, 1/2, 1/4):  w' = Proj_C(w + c s); re-adapt under w' -> y'
                                 keep w' at the first c with e(ybar, y') <= e(ybar, y)
        (none: w stays)

    ``phi(ybar)`` is taken on the feedback time-aligned to ``y`` by the progress along the
    tool path (:func:`~coadapt_ros.learning.align_feedback`): a person's pace carries no
    preference. (``align='task'`` aligns only the task-space terms and takes ``phi_P`` on the
    feedback as given: it comes closer to the correction in e but keeps the person's manner
    on fewer held-out situations.) ``w_D`` stays (:data:`FROZEN`), and an obstacle kind's
    upward deviation weight moves only in the sign of the feedback's manner
    (``manner_sign``). ``'paper'`` is the paper's update as printed (no re-adaptation).

    Parameters
    ----------
    store : WeightStore
        Where the weights, their iteration counts and the history live.
    rule : {'checked', 'paper'}
    endpoint_tolerance : float
        Feedback whose first or last configuration is further than this (rad, max over joints)
        from the adapted trajectory's is rejected.
    adapter : callable, optional
        ``adapter(y_D, var_D, scene, weights, kin, config)`` returning an AdaptationResult (its
        ``success``, ``status`` and ``trajectory`` are used) or a (T, 7) trajectory; the checked
        rule's re-adaptation. :func:`coadapt_ros.adaptation.adapt` by default.
    config : AdaptationConfig, optional
        Settings of the re-adaptation (use the robot's); ``update(..., adapt_config=)``
        overrides it for one call.
    eta : float
        Largest step of one weight at alpha = 1, a share of its box width, in (0, 1].
    lengths : sequence of float
        Step lengths the checked rule tries, in order (each > 0).
    align : {'all', 'task', 'none'} or bool
        Which features of the feedback are taken on it time-aligned to ``y``: all of them
        (``'all'``, ``True``), the task-space ones with ``phi_P`` on the feedback as given
        (``'task'``), or none (``'none'``, ``False``).
    manner_sign : bool
        Whether the step of an obstacle kind's upward deviation weight keeps the sign of the
        feedback's manner: never up for a kind the feedback passes around (a person lifts the
        tool on the way; that is no wish to go over the object), never down for one it passes
        above (:func:`path_manners`).
    frozen : sequence of str
        Fields of :class:`~coadapt_ros.rewards.RewardWeights` the checked rule leaves
        unchanged (:data:`FROZEN` by default; ``()`` moves every weight).
    posture_units : {'curvature', 'group'}
        The posture step in the reward's curvature (:func:`posture_step`, the default: one
        update carries the robot to the person's held posture) or scaled by the posture
        group's size like the other groups (:func:`scaled_step`; ablation).
    """

    def __init__(self, store, rule='checked', endpoint_tolerance=0.05, adapter=None,
                 config=None, eta=ETA, lengths=STEP_LENGTHS, align=True, frozen=FROZEN,
                 manner_sign=True, posture_units='curvature'):
        if rule not in LEARNING_RULES:
            raise ValueError(f'unknown learning rule {rule!r}; choose one of {LEARNING_RULES}')
        if isinstance(store, (str, os.PathLike)):
            raise ValueError(f'store must be a WeightStore, got the path {str(store)!r} '
                             '(pass WeightStore(path))')
        endpoint_tolerance = finite_float(endpoint_tolerance, 'endpoint_tolerance')
        if endpoint_tolerance < 0:
            raise ValueError(f'endpoint_tolerance must be >= 0, got {endpoint_tolerance!r}')
        eta = finite_float(eta, 'eta')
        if not 0.0 < eta <= 1.0:
            raise ValueError(f'eta must be in (0, 1], got {eta!r}')
        lengths = tuple(finite_float(c, 'step length') for c in lengths)
        if not lengths or min(lengths) <= 0.0:
            raise ValueError(f'lengths must be step lengths > 0, got {lengths!r}')
        fields = {f.name for f in dataclasses.fields(rewards.RewardWeights)}
        unknown = sorted(set(frozen) - fields)
        if unknown:
            raise ValueError(f'frozen names unknown weight fields {unknown}')
        self.store = store
        self.rule = rule
        self.endpoint_tolerance = endpoint_tolerance
        self.adapter = adapter
        self.config = config
        self.eta, self.lengths, self.align = eta, lengths, _alignment(align)
        self.manner_sign = bool(manner_sign)
        self.frozen = tuple(frozen)
        if posture_units not in POSTURE_UNITS:
            raise ValueError(f'posture_units must be one of {POSTURE_UNITS}, got '
                             f'{posture_units!r}')
        self.posture_units = posture_units

    @property
    def budget(self):
        """Return the most adaptations one checked update runs."""
        return len(self.lengths)

    def weights_for(self, scene):
        """Return the current weights for ``scene`` (its manipulated and obstacle kinds)."""
        return self.store.weights_for(scene.manipulated, scene.obstacle_kinds())

    def learning_error(self, feedback, adapted):
        """Return :func:`~coadapt_ros.learning.learning_error` of ``feedback``."""
        return learning_error(feedback, adapted)

    def update(self, adapted, feedback, y_D, var_D, scene, kin, feedback_times=None,
               adapt_config=None):
        """Update the scene's weights from one feedback trajectory and persist them.

        Parameters
        ----------
        adapted : array_like, shape (T, 7)
            Trajectory ``y`` the robot ran (adapted under the current weights).
        feedback : array_like, shape (N, 7)
            The user's better trajectory ``ybar``, any length; resampled to T by time.
        y_D, var_D : array_like, shape (T, 7)
            Imitation mean and variance the adaptation used.
        scene : Scene
            Obstacles, table and manipulated object of this context.
        kin : ArmKinematics
        feedback_times : array_like, shape (N,), optional
            Sample times of ``feedback``.
        adapt_config : AdaptationConfig, optional
            Re-adaptation settings of this call (the checked rule); the learner's by default.

        Returns
        -------
        new_weights : RewardWeights
            The projected weights, also saved in the store.
        report : UpdateReport
        """
        y = as_trajectory(adapted, 'adapted trajectory')
        rewards.check_models(scene, kin)
        ybar = prepare_feedback(feedback, y, feedback_times, self.endpoint_tolerance)
        kinds = tuple(sorted(scene.obstacle_kinds()))
        old = self.store.weights_for(scene.manipulated, kinds)
        iteration = {'base': self.store.iterations(scene.manipulated) + 1,
                     'obstacles': {kind: self.store.iterations(scene.manipulated, kind) + 1
                                   for kind in kinds}}
        alpha = {'base': learning_rate(iteration['base']),
                 'obstacles': {kind: learning_rate(i)
                               for kind, i in iteration['obstacles'].items()}}
        shown, phi_good = self._feedback_features(ybar, y, y_D, var_D, scene, kin)
        phi_bad = rewards.features(y, y_D, var_D, scene, kin)
        difference = type(old).from_vector(phi_good.vector(kinds) - phi_bad.vector(kinds),
                                           kinds)
        error = learning_error(ybar, y)
        common = (scene.manipulated, kinds, iteration, alpha, difference, error, old)
        if self.rule == 'paper':
            raw = coactive_step(old, phi_good, phi_bad, alpha['base'], alpha['obstacles'])
            new = raw.project()
            report = UpdateReport(*common, new, _clipped(raw, new, kinds), self.rule)
        else:
            direction = scaled_step(phi_good, phi_bad, kinds, len(y), self.eta)
            posture = feature_groups(kinds)[-1]
            if self.posture_units == 'curvature':
                direction[posture] = posture_step(phi_good, phi_bad, old.w_D, var_D)
            step = (alpha_vector(kinds, alpha['base'], alpha['obstacles'])
                    * direction * self._free(kinds))
            if self.manner_sign:
                step = _manner_signed(step, kinds, path_manners(kin.fk(shown), scene), scene)
            config = adapt_config if adapt_config is not None else self.config
            new, raw, length, after, trials = self._search(
                old, step, kinds, ybar, error, (y_D, var_D, scene, kin, config))
            report = UpdateReport(*common, new, _clipped(raw, new, kinds), self.rule,
                                  error_after=after, step={'length': length},
                                  accepted=new != old, adaptations=len(trials),
                                  trials=tuple(trials))
        self.store.record_update(scene.manipulated, new, report.to_dict())
        return new, report

    def _feedback_features(self, ybar, y, y_D, var_D, scene, kin):
        """Return the feedback as the rule reads it and its features ``phi(ybar)``."""
        if self.rule != 'checked' or self.align == 'none':
            return ybar, rewards.features(ybar, y_D, var_D, scene, kin)
        shown = align_feedback(ybar, y, kin)
        phi = rewards.features(shown, y_D, var_D, scene, kin)
        if self.align == 'task':   # the posture features on the feedback as given
            phi = dataclasses.replace(phi, w_P=rewards.posture_features(ybar, y_D, var_D))
        return shown, phi

    def _free(self, kinds):
        """Return 1 for each component of ``vector(kinds)`` the rule may move, else 0."""
        prefixes = tuple('w_O[' if name == 'obstacle' else name + '[' for name in self.frozen)
        return np.array([0.0 if name in self.frozen or name.startswith(prefixes) else 1.0
                         for name in component_names(kinds)])

    def _search(self, old, step, kinds, ybar, error, problem):
        """Try the step lengths in order; return (weights, raw, length, e after, trials)."""
        base = old.vector(kinds)
        trials = []
        for length in self.lengths:
            raw = type(old).from_vector(base + length * step, kinds)
            weights = raw.project()
            if weights == old:
                break   # nothing would change
            status, trajectory = self._adapt(weights, problem)
            after = None if trajectory is None else learning_error(ybar, trajectory)
            trials.append({'length': length, 'error': after, 'status': status})
            if after is not None and after <= error:
                return weights, raw, length, after, trials
        return old, old, 0.0, (float(error) if trials else None), trials

    def _adapt(self, weights, problem):
        """Run the adapter; return (status, trajectory or None when it failed)."""
        y_D, var_D, scene, kin, config = problem
        if self.adapter is None:
            from coadapt_ros import adaptation  # late: only the checked rule adapts
            result = adaptation.adapt(y_D, var_D, scene, weights, kin, config)
        else:
            result = self.adapter(y_D, var_D, scene, weights, kin, config)
        status = 'done'
        if hasattr(result, 'trajectory'):
            status = str(getattr(result, 'status', 'done'))
            if not getattr(result, 'success', True):
                return status, None
            result = result.trajectory
        trajectory = np.asarray(result, dtype=float)
        if trajectory.shape != np.shape(y_D) or not np.all(np.isfinite(trajectory)):
            return 'bad trajectory', None
        return status, trajectory


ALIGNMENTS = ('all', 'task', 'none')


def _alignment(align):
    """Return ``align`` as one of :data:`ALIGNMENTS` (``True``: 'all', ``False``: 'none')."""
    if align is True or align is False:
        return 'all' if align else 'none'
    if align not in ALIGNMENTS:
        raise ValueError(f'align must be one of {ALIGNMENTS} or a bool, got {align!r}')
    return align


def path_manners(tool_path, scene):
    """Return how a tool path passes each obstacle: ``'above'``, ``'around'`` or None.

    Per obstacle of ``scene.obstacles``, by the geometric tests of
    :mod:`coadapt_ros.synthetic.simulated_user` (over the object's top; never over its footprint).
    """
    from coadapt_ros.synthetic import simulated_user   # late: only the checked rule judges paths
    return tuple('above' if simulated_user.goes_above(tool_path, o)
                 else 'around' if simulated_user.goes_around(tool_path, o) else None
                 for o in scene.obstacles)


def _manner_signed(step, kinds, manners, scene):
    """Return ``step`` with each kind's dev_z step signed by the feedback's manner."""
    out = np.array(step, dtype=float)
    start = rewards.N_JOINTS + 1
    for index, kind in enumerate(kinds):
        seen = {m for m, o in zip(manners, scene.obstacles) if o.kind == kind}
        up = start + rewards.OBSTACLE_FEATURES * index + 3
        if seen == {'around'}:
            out[up] = min(out[up], 0.0)
        elif seen == {'above'}:
            out[up] = max(out[up], 0.0)
    return out


def _clipped(raw, new, kinds):
    """Return how many components the projection onto C changed."""
    return int(np.count_nonzero(raw.vector(kinds) != new.vector(kinds)))
