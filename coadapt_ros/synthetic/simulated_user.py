"""A simulated user for co-active learning: hidden true weights and alpha-informative feedback.

No human is at hand in tests, experiments or the demo, so this module plays the user of the
standard co-active learning protocol (Shivaswamy and Joachims): it holds hidden true weights
``w*`` per manipulated object (its context), and, given the trajectory ``y`` the robot ran,
returns an improvement ``ybar`` that is *alpha-informative*::

    f*(ybar) - f*(y) >= alpha * (f*(y*) - f*(y)),     f*(y) = w* . phi(y)

where ``y*`` is the adaptation under ``w*`` (the best trajectory the user can think of) and
``phi`` is :func:`coadapt_ros.rewards.features`. ``ybar`` is ``y`` blended towards ``y*`` in
joint space, ``ybar = y + beta (y* - y)``, optionally plus smooth noise that vanishes at both
ends (a person never repeats a movement exactly); the smallest ``beta`` of a grid that is
alpha-informative, verified collision-free (exact forward kinematics against every obstacle
sphere and the table) and, when ``y*`` follows the user's manner, follows it too, is used.

The two contexts of the paper's experiments (Section V) are built in:

* ``leaking_bottle``: go *around* bowls (a sideways deviation preference; never over a bowl);
* ``knife``: go *above* the duck toy (an upward deviation preference).

The geometric tests of a manner, :func:`goes_around` and :func:`goes_above`, decide from the
tool path alone whether a trajectory followed the user's preference. An obstacle is the
paper's sphere of centre ``O_k`` and *minimum safety distance* ``d_k``; the object inside it
is smaller, its horizontal footprint a disc of radius ``FOOTPRINT * d_k`` (0.75 d_k by
default). "Around" never passes over that footprint; "above" passes over the object's top,
within ``TOP * d_k`` (0.5 d_k) of its vertical axis, higher than the centre wherever it is
over the footprint.
"""

import dataclasses
import functools

import numpy as np

from coadapt_ros import rewards
from coadapt_ros.util.validation import finite_float, finite_rows

#: Manner names a context can prefer.
MANNERS = ('around', 'above')
#: Tool-point penetration (m) still counted as collision-free (solver tolerance).
COLLISION_TOLERANCE = 1e-3
#: Radius of an object's horizontal footprint as a share of its safety radius d_k: d_k is the
#: minimum safety distance from the centre, the object itself is smaller (see goes_around).
FOOTPRINT = 0.75
#: "Above" crosses within this share of d_k of the obstacle's vertical axis (over its top).
TOP = 0.5


# --------------------------------------------------------------------------- geometry
def horizontal_distance(tool_path, obstacle):
    """Return the horizontal distance (m) of each tool point to an obstacle's vertical axis.

    Parameters
    ----------
    tool_path : array_like, shape (T, 3)
        Tool points in the base frame (m).
    obstacle : Obstacle
        The sphere.

    Returns
    -------
    numpy.ndarray, shape (T,)
    """
    path = _points(tool_path)
    return np.linalg.norm(path[:, :2] - obstacle.center[:2], axis=1)


def goes_around(tool_path, obstacle, footprint=FOOTPRINT):
    """Return whether the path never passes over the obstacle's horizontal footprint.

    Parameters
    ----------
    tool_path : array_like, shape (T, 3)
        Tool points in the base frame (m).
    obstacle : Obstacle
        The sphere of centre ``O_k`` and radius ``d_k``.
    footprint : float
        Radius of the physical object's footprint disc as a share of ``d_k``, in (0, 1].

    Notes
    -----
    The paper's ``d_k`` is the *minimum safety distance* from the centre (Section V), a sphere
    larger than the object it guards; the issue defines "around" as never passing over the
    object's horizontal footprint. The footprint is therefore the disc of radius
    ``footprint * d_k`` (:data:`FOOTPRINT` by default) around the centre's vertical axis, and
    "around" means every tool point stays outside it, at any height. A minimum-deviation
    avoidance that slides along the safety sphere's side at a height other than the centre's
    enters the ``d_k`` disc a little (the sphere is narrower there) without ever being over
    the object: it counts as around.
    """
    radius = _footprint_radius(obstacle, footprint)
    return bool(np.all(horizontal_distance(tool_path, obstacle) >= radius))


def goes_above(tool_path, obstacle, inner=TOP, footprint=FOOTPRINT):
    """Return whether the path passes over the obstacle's top.

    Parameters
    ----------
    tool_path : array_like, shape (T, 3)
        Tool points in the base frame (m).
    obstacle : Obstacle
        The sphere of centre ``O_k`` and radius ``d_k``.
    inner : float
        The path must come within ``inner * d_k`` of the centre's vertical axis (over the
        top's middle, :data:`TOP` by default; 1 accepts any entry into the ``d_k`` disc).
    footprint : float
        Footprint radius as a share of ``d_k`` (see :func:`goes_around`).

    Notes
    -----
    Besides crossing within ``inner * d_k`` of the axis, every tool point over the footprint
    disc must be higher than the centre, so a collision-free path is over the sphere there,
    never beside or under it. With ``inner <= footprint`` "above" and "around" exclude each
    other; a path that only grazes the footprint's rim (between ``inner`` and ``footprint``)
    is neither.
    """
    if not 0.0 < inner <= 1.0:
        raise ValueError(f'inner must be in (0, 1], got {inner!r}')
    path = _points(tool_path)
    horizontal = horizontal_distance(path, obstacle)
    over = horizontal < _footprint_radius(obstacle, footprint)
    if not np.any(horizontal <= inner * obstacle.radius):
        return False
    return bool(np.all(path[over, 2] > obstacle.center[2]))


def _footprint_radius(obstacle, footprint):
    """Return the footprint disc's radius (m), ``footprint * d_k``, or raise ValueError."""
    if not 0.0 < footprint <= 1.0:
        raise ValueError(f'footprint must be in (0, 1], got {footprint!r}')
    return footprint * obstacle.radius


def follows_manner(tool_path, scene, manner, kinds=None, footprint=FOOTPRINT):
    """Return whether the tool path follows ``manner`` for every obstacle of ``kinds``.

    ``'around'`` is :func:`goes_around`, ``'above'`` :func:`goes_above` (its default ``inner``),
    both with the same ``footprint``.

    Parameters
    ----------
    tool_path : array_like, shape (T, 3)
        Tool points (m).
    scene : Scene
        The obstacles.
    manner : {'around', 'above'}
        The preferred way of avoiding them.
    kinds : iterable of str, optional
        Obstacle kinds the preference is about; all kinds if omitted.
    footprint : float
        Footprint radius as a share of ``d_k`` (see :func:`goes_around`).
    """
    if manner not in MANNERS:
        raise ValueError(f'unknown manner {manner!r}; choose one of {MANNERS}')
    test = goes_around if manner == 'around' else goes_above
    chosen = [o for o in scene.obstacles if kinds is None or o.kind in set(kinds)]
    return all(test(tool_path, obstacle, footprint=footprint) for obstacle in chosen)


def clearance(tool_path, scene):
    """Return the smallest distance (m) of the path to any obstacle surface (inf if none)."""
    path = _points(tool_path)
    gaps = [np.min(np.linalg.norm(path - o.center, axis=1)) - o.radius for o in scene.obstacles]
    return float(min(gaps)) if gaps else float('inf')


def is_collision_free(trajectory, scene, kin, tolerance=COLLISION_TOLERANCE):
    """Return whether a joint trajectory keeps its tool point outside every obstacle sphere.

    The adaptation's own verifier (:func:`coadapt_ros.adaptation.verify`, exact forward
    kinematics at every time step) with a person's demonstration in mind: the tool point
    against the safety spheres and the table plane, and the joint limits (1e-6 rad), accepting
    ``tolerance`` (m) of penetration (the solver's accuracy); not the velocity limits nor the
    whole arm (a correction is resampled and checked again by the learner).
    """
    from coadapt_ros import adaptation  # imported late: the optimiser is only needed here

    joints = np.asarray(trajectory, dtype=float)
    return adaptation.verify(joints, joints, scene, kin, _tool_point_check(tolerance)).ok


@functools.lru_cache(maxsize=8)
def _tool_point_check(tolerance):
    """Return the verifier's settings of :func:`is_collision_free` (tool point, no speeds)."""
    from coadapt_ros import adaptation
    return adaptation.AdaptationConfig(clearance_tol=float(tolerance), limit_tol=1e-6,
                                       velocity_limits=False, whole_arm=False)


def _points(tool_path):
    """Return a tool path as a finite float (T >= 1, 3) array or raise ValueError."""
    return finite_rows(tool_path, 3, 'tool path')


# --------------------------------------------------------------------------- contexts
@dataclasses.dataclass(frozen=True)
class UserContext:
    """What a simulated user wants when one kind of object is being manipulated.

    Attributes
    ----------
    manipulated : str
        Manipulated object kind (the context key).
    weights : RewardWeights
        Hidden true weights ``w*`` (obstacle weights for the kinds it cares about).
    manner : str
        ``'around'`` or ``'above'``: how it wants obstacles of ``obstacle_kinds`` avoided.
    obstacle_kinds : tuple of str
        Obstacle kinds the manner is about.
    description : str
        One line for people.
    """

    manipulated: str
    weights: object
    manner: str
    obstacle_kinds: tuple
    description: str = ''

    def __post_init__(self):
        """Check the manner and that the true weights cover the named obstacle kinds."""
        if self.manner not in MANNERS:
            raise ValueError(f'unknown manner {self.manner!r}; choose one of {MANNERS}')
        if not isinstance(self.weights, rewards.RewardWeights):
            raise ValueError(f'true weights must be RewardWeights, got '
                             f'{type(self.weights).__name__}')
        if isinstance(self.obstacle_kinds, str):
            raise ValueError(f'obstacle_kinds must be a sequence of kinds, got the single '
                             f'string {self.obstacle_kinds!r}')
        missing = [k for k in self.obstacle_kinds if k not in self.weights.obstacle]
        if missing:
            raise ValueError(f'true weights lack obstacle weights for {missing}')
        object.__setattr__(self, 'obstacle_kinds', tuple(self.obstacle_kinds))


#: True deviation weights [distance, dev_x, dev_y, dev_z] of the paper's two users.
AROUND_BOWL = (0.0, -60.0, 0.0, -10.0)
ABOVE_DUCK = (0.0, -20.0, 0.0, 60.0)


def paper_contexts(scale=1.0):
    """Return the paper's two user contexts, keyed by manipulated object kind.

    Parameters
    ----------
    scale : float
        Factor on the true obstacle weights :data:`AROUND_BOWL` and :data:`ABOVE_DUCK`
        (clipped into the box C).

    Returns
    -------
    dict
        ``{'leaking_bottle': UserContext (around bowls), 'knife': UserContext (above duck)}``.

    Notes
    -----
    With :func:`coadapt_ros.rewards.features` a deviation weight ``w_dev`` rewards the tool
    moving away from the imitation along ``w_dev`` near the obstacle. The bottle user wants the
    tool to move sideways towards the robot (-x; the transfers run along y, and the arm has
    room on that side) and a little down near a bowl: sideways makes passing beside it pay,
    down makes rising over it cost. The knife user wants it to move up near the duck, and a
    little towards the robot, which keeps the lift above the duck when the duck stands on the
    robot's side of the path (up alone then lets the adaptation swing around it). The values
    were chosen so that the adaptation under them, ``y*``, follows the manner in every one of a
    grid of obstacle positions (+-5 cm, +-3 cm) of the shipped scenarios. The other weights are
    the paper's initial ones (w_D = 30, w_C = 10, w_B = w_S = 0), so the users differ from the
    robot's initial belief only in the response to the obstacle.
    """
    scale = finite_float(scale, 'scale')
    if scale < 0:
        raise ValueError(f'scale must be >= 0 (a negative one turns the preferences round), '
                         f'got {scale}')
    base = rewards.RewardWeights.initial()
    bottle = dataclasses.replace(base, obstacle={'bowl': scale * np.array(AROUND_BOWL)})
    knife = dataclasses.replace(base, obstacle={'duck': scale * np.array(ABOVE_DUCK)})
    return {
        'leaking_bottle': UserContext('leaking_bottle', bottle.project(), 'around', ('bowl',),
                                      'leaking bottle: go around bowls, never over them'),
        'knife': UserContext('knife', knife.project(), 'above', ('duck',),
                             'knife: go above the duck toy'),
    }


# --------------------------------------------------------------------------- the user
@dataclasses.dataclass(frozen=True)
class UserFeedback:
    """One answer of the simulated user.

    Attributes
    ----------
    trajectory : numpy.ndarray, shape (T, 7) or None
        The feedback ``ybar``; None when the user is satisfied (``y`` is as good as ``y*``).
    optimal : numpy.ndarray, shape (T, 7)
        ``y*``, the adaptation under the true weights.
    blend : float
        ``beta`` used (0 when satisfied).
    gain : float
        ``f*(ybar) - f*(y)``.
    optimal_gain : float
        ``f*(y*) - f*(y)`` (the regret of ``y``).
    noise_scale : float
        Share of the user's noise amplitude in ``ybar`` (1, halved while the noisy feedback
        collided, left the manner or was not informative, 0 for none).
    """

    trajectory: object
    optimal: object
    blend: float
    gain: float
    optimal_gain: float
    noise_scale: float

    @property
    def noisy(self):
        """Return whether ``ybar`` carries noise."""
        return self.noise_scale > 0

    @property
    def informativeness(self):
        """Return ``gain / optimal_gain`` (the achieved alpha; 1 when satisfied)."""
        return 1.0 if self.optimal_gain <= 0 else self.gain / self.optimal_gain


class SimulatedUser:
    """A user with hidden true weights per context who answers with alpha-informative feedback.

    Parameters
    ----------
    contexts : dict, optional
        Manipulated kind -> :class:`UserContext`; :func:`paper_contexts` by default.
    alpha : float
        Required informativeness in (0, 1].
    noise : float
        Amplitude (rad) of the smooth feedback noise; 0 for none.
    adapter : callable, optional
        ``adapter(y_D, var_D, scene, weights, kin) -> (T, 7) trajectory`` computing ``y*``;
        :func:`coadapt_ros.adaptation.adapt` by default.
    blends : sequence of float
        Blend factors tried, smallest first; 1 (``ybar = y*``) is always tried last.
    seed : int, optional
        Seed of the noise.
    satisfied_below : float
        The user gives no feedback when ``f*(y*) - f*(y)`` is at most this.
    show_manner : bool
        Only give feedback that itself follows the user's manner (when ``y*`` does): a person
        who wants the bottle around the bowl does not demonstrate a path over it.
    """

    def __init__(self, contexts=None, alpha=0.5, noise=0.0, adapter=None,
                 blends=(0.5, 0.6, 0.7, 0.8, 0.9), seed=None, satisfied_below=1e-6,
                 show_manner=True):
        alpha, noise = finite_float(alpha, 'alpha'), finite_float(noise, 'noise')
        satisfied_below = finite_float(satisfied_below, 'satisfied_below')
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f'alpha must be in (0, 1], got {alpha!r}')
        if not np.isfinite(noise) or noise < 0:
            raise ValueError(f'noise must be a finite number >= 0, got {noise!r}')
        self.contexts = dict(contexts) if contexts is not None else paper_contexts()
        self.alpha = float(alpha)
        self.noise = float(noise)
        self.adapter = adapter if adapter is not None else default_adapter
        self.blends = tuple(sorted(float(b) for b in blends if 0.0 < b < 1.0)) + (1.0,)
        self.satisfied_below = float(satisfied_below)
        self.show_manner = bool(show_manner)
        self._rng = np.random.default_rng(seed)

    def context(self, scene):
        """Return the :class:`UserContext` of ``scene``'s manipulated object."""
        try:
            return self.contexts[scene.manipulated]
        except KeyError:
            raise ValueError(f'the simulated user has no preference for manipulating '
                             f'{scene.manipulated!r}; known: {sorted(self.contexts)}') from None

    def true_weights(self, scene):
        """Return ``w*`` for ``scene`` (obstacle kinds the user does not care about get 0)."""
        truth = self.context(scene).weights
        kinds = scene.obstacle_kinds()
        base = truth.for_kinds(kinds)
        obstacle = {k: truth.obstacle[k] if k in truth.obstacle else base.obstacle[k]
                    for k in kinds}
        return dataclasses.replace(base, obstacle=obstacle)

    def true_reward(self, trajectory, y_D, var_D, scene, kin):
        """Return ``f*(y) = w* . phi(y)``."""
        weights = self.true_weights(scene)
        return float(weights.dot(rewards.features(trajectory, y_D, var_D, scene, kin)))

    def optimal(self, y_D, var_D, scene, kin):
        """Return ``y*``, the adaptation under the true weights, shape (T, 7)."""
        return np.asarray(self.adapter(y_D, var_D, scene, self.true_weights(scene), kin),
                          dtype=float)

    def follows_manner(self, trajectory, scene, kin):
        """Return whether a joint trajectory avoids the scene's obstacles the user's way."""
        context = self.context(scene)
        return follows_manner(kin.fk(np.asarray(trajectory, dtype=float)), scene,
                              context.manner, context.obstacle_kinds)

    def feedback(self, adapted, y_D, var_D, scene, kin, optimal=None):
        """Return an alpha-informative, collision-free improvement of ``adapted``.

        Parameters
        ----------
        adapted : array_like, shape (T, 7)
            The trajectory ``y`` the robot ran.
        y_D, var_D : array_like, shape (T, 7)
            Imitation mean and variance of the context.
        scene : Scene
            The context.
        kin : ArmKinematics
            Kinematics of the arm.
        optimal : array_like, shape (T, 7), optional
            ``y*`` if already computed (else :meth:`optimal` is called).

        Returns
        -------
        UserFeedback
            ``trajectory`` is None when the user is satisfied.

        Raises
        ------
        ValueError
            If even ``y*`` is not a collision-free improvement (the user has nothing to show).
        """
        y = np.array(adapted, dtype=float)
        y_star = (self.optimal(y_D, var_D, scene, kin) if optimal is None
                  else np.array(optimal, dtype=float))
        if y_star.shape != y.shape:
            raise ValueError(f'y* has shape {y_star.shape}, the adapted trajectory {y.shape}')
        score = self._scorer(y_D, var_D, scene, kin)
        f_y = score(y)
        regret = score(y_star) - f_y
        if regret <= self.satisfied_below:
            return UserFeedback(None, y_star, 0.0, 0.0, float(regret), 0.0)
        noise = self._noise(y.shape)
        # y* touches the obstacles' safety spheres, so the full noise often collides there:
        # halve it a few times before giving up on noise.
        scales = (1.0, 0.5, 0.25, 0.125, 0.0) if self.noise > 0 else (0.0,)
        manner = self.show_manner and self.follows_manner(y_star, scene, kin)
        for scale in scales:
            for beta in self.blends:
                candidate = y + beta * (y_star - y) + scale * noise
                gain = score(candidate) - f_y
                if (gain >= self.alpha * regret
                        and is_collision_free(candidate, scene, kin)
                        and (not manner or self.follows_manner(candidate, scene, kin))):
                    return UserFeedback(candidate, y_star, beta, float(gain), float(regret),
                                        scale)
        raise ValueError('the simulated user found no collision-free alpha-informative '
                         'feedback: y* itself collides or scores no better than y')

    def _scorer(self, y_D, var_D, scene, kin):
        """Return ``f*`` as a function of a trajectory."""
        weights = self.true_weights(scene)
        return lambda y: float(weights.dot(rewards.features(y, y_D, var_D, scene, kin)))

    def _noise(self, shape):
        """Return smooth noise (T, d) that is zero at both ends: a few random sine bumps."""
        steps = np.linspace(0.0, 1.0, shape[0])[:, None]
        noise = np.zeros(shape)
        for harmonic in (1, 2, 3):
            amplitude = self._rng.normal(0.0, self.noise / harmonic, size=shape[1])
            noise += amplitude * np.sin(np.pi * harmonic * steps)
        return noise


def default_adapter(y_D, var_D, scene, weights, kin):
    """Adapt with :func:`coadapt_ros.adaptation.adapt` and return its trajectory (T, 7)."""
    from coadapt_ros import adaptation  # imported late: the optimiser is only needed here
    return adaptation.adapt(y_D, var_D, scene, weights, kin).trajectory
