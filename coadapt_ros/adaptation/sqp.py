"""The trust-region SQP of one window (TrajOpt-style), and its window solver for the driver.

The iterate Y is linearised (:mod:`~coadapt_ros.adaptation.iterate`) and the window QP
(:mod:`~coadapt_ros.adaptation.qp`) gives a step dY inside a box trust region. A step is
accepted if the exact l1 merit ``F + mu * violation (+ terminal_penalty |Y(T-1) - goal|)``
improves by at least ``accept_ratio`` of the predicted improvement; the penalty mu is raised
tenfold while violations remain. A window converges when the QP predicts no improvement;
after an accepted step inside the trust region the confirming QP is skipped where
:func:`~coadapt_ros.adaptation.certificates.confirms_optimum` says so.

:class:`SQPWindowSolver` carries what one window leaves the next: the window QPs (one per
length, terminal flag and body rows), the shifted primal/dual solution and, when one sample
is kept per window, the shifted iterate with everything computed on it.
"""

from dataclasses import dataclass
from functools import partial
import time

import numpy as np

from coadapt_ros.adaptation.certificates import confirms_optimum
from coadapt_ros.adaptation.iterate import linearise
from coadapt_ros.adaptation.qp import WindowQP
from coadapt_ros.adaptation.results import WindowOutcome


@dataclass
class SQPResult:
    """The SQP's end on one window: the outcome and what the next window starts from.

    Attributes
    ----------
    lin : Iterate
        The last accepted iterate.
    status, reason : str
        As in :class:`~coadapt_ros.adaptation.results.WindowOutcome`.
    iterations, qp_solves, qp_iterations : int
    warm : tuple or None
        (x, duals) of the last QP in OSQP's layout, at dY = 0.
    qp : WindowQP
        The QP last used (the body-row twin if the window switched to it).
    """

    lin: object
    status: str
    reason: str
    iterations: int
    qp_solves: int
    qp_iterations: int
    warm: tuple
    qp: WindowQP


def sqp_window(problem, qp, lin, deadline, warm, body_qp=None):
    """Run the trust-region SQP on one window starting from the iterate ``lin``.

    Parameters
    ----------
    problem : Problem
    qp : WindowQP
        The window's QP.
    lin : Iterate
        The starting iterate.
    deadline : float
        ``time.perf_counter()`` past which the window stops ('time_limit').
    warm : tuple or None
        OSQP warm start (x, duals) in ``qp``'s layout.
    body_qp : callable, optional
        Returns the window's QP with body rows; used from the first iterate with a sphere
        near an object or the table on.

    Returns
    -------
    SQPResult
    """
    config = problem.config
    mu = config.penalty
    radius = config.trust_region
    terminal = qp.terminal
    merit, cost, violation = problem.merit(lin, mu, terminal)
    gradient_scale = float(abs(lin.evaluation.grad).max())
    solves = admm = 0

    def end(status, reason, iterations):
        return SQPResult(lin, status, reason, iterations, solves, admm, warm, qp)

    def finish(iterations):
        if violation > config.constraint_tol:
            return end('infeasible', f'constraints violated by {violation:.3g} m at the '
                       'largest penalty', iterations)
        return end('converged', '', iterations)

    for iteration in range(1, config.max_sqp_iterations + 1):
        if time.perf_counter() > deadline:
            return end('time_limit', 'time limit reached', iteration - 1)
        if body_qp is not None and not qp.body_slots and lin.body_near:
            twin = body_qp()
            twin.penalty_used = qp.penalty_used
            warm = None if warm is None else twin.shift_warm(qp, warm, 0)
            qp = twin
        solution = qp.solve(lin, radius, mu, warm)
        solves += 1
        admm += solution.iterations
        step = solution.step
        if step is None:
            radius *= 0.25
            warm = None
            if radius < config.trust_region_min:
                return end('infeasible', f'QP solver status {solution.status!r}', iteration)
            continue
        warm = (np.zeros_like(solution.x), solution.duals)  # dY = 0: the iterate moved there
        predicted = merit - (cost + solution.value)
        tol = config.f_tol * max(1.0, abs(merit))
        step_size = float(abs(step).max())
        if predicted <= tol or step_size <= config.step_tol:
            if violation <= config.constraint_tol or mu >= config.penalty_max:
                return finish(iteration)
            mu = min(10.0 * mu, config.penalty_max)
            merit, cost, violation = problem.merit(lin, mu, terminal)
            continue
        candidate = lin.moved(step)
        new_merit, new_cost, new_violation = problem.merit(candidate, mu, terminal)
        actual = merit - new_merit
        ratio = actual / predicted
        if ratio >= config.accept_ratio:
            binding = step_size >= 0.99 * radius
            if ratio > 0.75 and binding:
                radius = min(2.0 * radius, config.trust_region_max)
            lin, merit, cost, violation = candidate, new_merit, new_cost, new_violation
            if (not binding and abs(actual - predicted) <= tol
                    and violation <= config.constraint_tol
                    and confirms_optimum(qp, candidate, solution.duals,
                                         config.kkt_tol * max(1.0, gradient_scale), tol)):
                return finish(iteration)
        else:
            # shrink below the rejected step (a radius the step did not reach would give the
            # same QP and the same step again)
            radius = 0.25 * min(radius, step_size)
            if radius < config.trust_region_min:
                if violation <= config.constraint_tol:
                    return finish(iteration)
                return end('infeasible', 'trust region collapsed with the constraints still '
                           'violated', iteration)
    return end('iteration_limit', f'SQP iteration limit ({config.max_sqp_iterations}) reached',
               config.max_sqp_iterations)


class SQPWindowSolver:
    """Window solver of the driver: the trust-region SQP with the window QPs.

    Parameters
    ----------
    problem : Problem
    """

    def __init__(self, problem):
        self.problem = problem
        self._qps = {}
        self._previous = None   # (SQPResult, samples kept) of the window before

    def _qp(self, L, terminal, body):
        """Return the (cached) window QP of length L, with body rows if ``body``."""
        key = (L, terminal, bool(body))
        if key not in self._qps:
            self._qps[key] = WindowQP(self.problem, L, terminal, bool(body))
        return self._qps[key]

    def _iterate(self, window, y):
        """Return the window's starting iterate: the shifted previous one, else fresh FK."""
        if self._previous is not None:
            last, keep = self._previous
            if keep == 1:
                lin = last.lin.shifted(window.rollout_time)
                if (lin is not None and lin.L == window.length and lin.first == window.first
                        and not (lin.y_fixed != y[window.start]).any()):
                    return lin
        return linearise(self.problem, window.first, y[window.start], y[window.times],
                         window.rollout_time)

    def solve(self, window, y, deadline):
        """Solve the window of the trajectory ``y`` (T, 7); return its ``WindowOutcome``."""
        problem = self.problem
        lin = self._iterate(window, y)
        L, terminal = window.length, window.terminal
        # whole arm: windows with a sphere near an object or the table get the body rows
        body = problem.whole_arm and lin.body_near
        qp = self._qp(L, terminal, body)
        if self._previous is None:
            warm = qp.cold_start()
        else:
            last, keep = self._previous
            warm = qp.shift_warm(last.qp, last.warm, keep)
        twin = None
        if problem.whole_arm and not body:   # switched to if an iterate comes near
            twin = partial(self._qp, L, terminal, True)
        try:
            result = sqp_window(problem, qp, lin, deadline, warm, twin)
        except RuntimeError as exc:
            result = SQPResult(lin, 'infeasible', str(exc), 0, 0, 0, None, qp)
        self._previous = (result, window.keep)
        return WindowOutcome(result.lin.Y, result.status, result.reason, result.iterations,
                             result.qp_solves, result.qp_iterations, result.lin.next_y)
