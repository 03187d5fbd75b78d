"""SLSQP as a window solver: the reference, ``scipy.optimize.minimize(method='SLSQP')``.

Each window's nonlinear problem (the same cost and constraints as the SQP's: tool rows,
limits, velocity limits, the terminal goal and, with ``whole_arm``, the body pairs of the
samples and of the segment midpoints near the window's start) goes to SLSQP, the analogue of
the paper's fmincon. Far slower than the SQP; the bench compares the two. (The tool's d_k at
the segment midpoints, which the SQP also models, is left to the verification here.)
"""

import numpy as np
from scipy.optimize import minimize
import scipy.sparse as sp

from coadapt_ros.adaptation.iterate import segment_midpoints
from coadapt_ros.adaptation.problem import window_evaluation
from coadapt_ros.adaptation.results import WindowOutcome

#: The body constraints: the pairs closer than this (m) at a window's start.
BODY_DISTANCE = 0.1


class WindowNLP:
    """The nonlinear window problem for ``scipy.optimize.minimize(method='SLSQP')``."""

    def __init__(self, problem, times, y_fixed, terminal, Y0=None):
        self.problem, self.times, self.y_fixed = problem, times, y_fixed
        self.terminal = terminal
        self.L = times.size
        self._key, self._fk, self._chain = None, None, None
        self._mid_key, self._mid_chain = None, None
        self.body_pairs = self.mid_pairs = None
        if problem.whole_arm and Y0 is not None:
            # whole arm: the (sample, object, sphere) pairs near the start of the window
            gap = problem.body_gaps(problem.kin.chain_pass(Y0).centres)
            near = np.nonzero(gap < BODY_DISTANCE)
            if near[0].size:
                self.body_pairs = near
            if problem.segments:   # and of the segments into the samples (their midpoints)
                gap = problem.body_gaps(problem.kin.chain_pass(self._midpoints(Y0)).centres,
                                        segments_from=0)
                near = np.nonzero(gap < BODY_DISTANCE)
                if near[0].size:
                    self.mid_pairs = near

    def _midpoints(self, Y):
        """Return the segment midpoints (L, 7) ``(Y(t-1) + Y(t)) / 2``, Y(-1) = y_fixed."""
        return segment_midpoints(self.y_fixed, Y)

    def _mid(self, x):
        key = x.tobytes()
        if key != self._mid_key:
            self._mid_key = key
            self._mid_chain = self.problem.kin.chain_pass(self._midpoints(x.reshape(self.L, 7)))
        return self._mid_chain

    def _kinematics(self, x):
        key = x.tobytes()
        if key != self._key:
            self._key = key
            self._chain = self.problem.kin.chain_pass(x.reshape(self.L, 7))
            self._fk = self._chain.tool, self._chain.jac
        return self._fk

    def _body(self, x, segments=False):
        """Return the gaps (P,) of the window's near body pairs (>= 0: clear)."""
        p = self.problem
        self._kinematics(x)
        chain = self._mid(x) if segments else self._chain
        t, k, s = self.mid_pairs if segments else self.body_pairs
        centres = chain.centres[t, s]
        out = centres[:, 2] - p.body_height[s]
        on_object = k < p.K
        out[on_object] = (np.linalg.norm(centres[on_object] - p.centers[k[on_object]], axis=1)
                          - p.body_clear[k[on_object], s[on_object]])
        if segments:
            out += np.where(on_object, p.segment_relief, p.segment_table_relief)
        return out

    def _body_jac(self, x, segments=False):
        """Return the Jacobian (P, 7L) of :meth:`_body`."""
        p = self.problem
        self._kinematics(x)
        chain = self._mid(x) if segments else self._chain
        t, k, s = self.mid_pairs if segments else self.body_pairs
        jac = p.kin.sphere_jacobians(chain, t, s)                        # (P, 3, 7)
        normal = np.zeros((t.size, 3))
        normal[:, 2] = 1.0
        on_object = k < p.K
        diff = chain.centres[t[on_object], s[on_object]] - p.centers[k[on_object]]
        normal[on_object] = diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-9)[:, None]
        out = np.zeros((t.size, 7 * self.L))
        row = np.einsum('pa,pai->pi', normal, jac)
        columns = 7 * t[:, None] + np.arange(7)
        if not segments:
            out[np.arange(t.size)[:, None], columns] = row
            return out
        out[np.arange(t.size)[:, None], columns] = 0.5 * row   # d q_mid / dY(t) = I / 2
        later = t > 0                                         # and / dY(t-1) in the window
        out[np.flatnonzero(later)[:, None], columns[later] - 7] = 0.5 * row[later]
        return out

    def objective(self, x):
        """Return the window cost F (to minimise) and its gradient, shape (7L,)."""
        p = self.problem
        tool, jac = self._kinematics(x)
        terms = p.sample_terms(self.times[0], x.reshape(self.L, 7), self.y_fixed, tool, jac)
        evaluation = window_evaluation(p, terms, self.L)
        return evaluation.cost, evaluation.grad.ravel()

    def constraints(self):
        """Return the SLSQP constraint dictionaries (inequalities >= 0, terminal equality)."""
        p, L = self.problem, self.L
        cons = [{'type': 'ineq', 'fun': self._clearance, 'jac': self._clearance_jac}]
        if self.body_pairs is not None:
            cons.append({'type': 'ineq', 'fun': self._body, 'jac': self._body_jac})
        if self.mid_pairs is not None:
            cons.append({'type': 'ineq', 'fun': lambda x: self._body(x, True),
                         'jac': lambda x: self._body_jac(x, True)})
        if p.max_step is not None:
            diff = sp.eye(7 * L, format='csr') - sp.eye(7 * L, k=-7, format='csr')
            diff = diff.toarray()
            offset = np.zeros(7 * L)
            offset[:7] = self.y_fixed
            bound = p.max_steps[self.times].reshape(-1)
            cons.append({'type': 'ineq', 'fun': lambda x: bound - (diff @ x - offset),
                         'jac': lambda x: -diff})
            cons.append({'type': 'ineq', 'fun': lambda x: bound + (diff @ x - offset),
                         'jac': lambda x: diff})
        if self.terminal:
            select = np.zeros((7, 7 * L))
            select[:, 7 * (L - 1):] = np.eye(7)
            goal = p.goal
            cons.append({'type': 'eq', 'fun': lambda x: x[7 * (L - 1):] - goal,
                         'jac': lambda x: select})
        return cons

    def _clearance(self, x):
        p = self.problem
        tool, _ = self._kinematics(x)
        dist = np.linalg.norm(tool[None] - p.centers[:, None], axis=2)
        return np.concatenate([(dist - p.clear_min[:, None]).ravel(),
                               tool[:, 2] - p.height_min])

    def _clearance_jac(self, x):
        p, L = self.problem, self.L
        tool, jac = self._kinematics(x)
        diff = tool[None] - p.centers[:, None]
        dist = np.maximum(np.linalg.norm(diff, axis=2), 1e-9)
        grad_obs = np.einsum('kta,tai->kti', diff / dist[:, :, None], jac)
        out = np.zeros((p.K * L + L, 7 * L))
        rows = np.arange(L)
        for k in range(p.K):
            for a in range(7):
                out[k * L + rows, 7 * rows + a] = grad_obs[k, :, a]
        for a in range(7):
            out[p.K * L + rows, 7 * rows + a] = jac[:, 2, a]
        return out


def slsqp_window(problem, times, y_fixed, Y0, terminal):
    """Solve one window with SLSQP from Y0 (L, 7); return (Y (L, 7), scipy's result)."""
    nlp = WindowNLP(problem, times, y_fixed, terminal, Y0)
    bounds = list(zip(np.tile(problem.lower, times.size), np.tile(problem.upper, times.size)))
    result = minimize(nlp.objective, Y0.ravel(), jac=True, method='SLSQP', bounds=bounds,
                      constraints=nlp.constraints(),
                      options={'maxiter': problem.config.max_sqp_iterations * 10,
                               'ftol': 1e-10})
    Y = np.clip(result.x.reshape(times.size, 7), problem.lower, problem.upper)
    return Y, result


class SLSQPWindowSolver:
    """Window solver of the driver: SLSQP on each window's nonlinear problem.

    SLSQP exits other than its iteration limit (e.g. line-search trouble at a converged
    point) do not stop the run: the final verification judges the trajectory.

    Parameters
    ----------
    problem : Problem
    """

    def __init__(self, problem):
        self.problem = problem

    def solve(self, window, y, deadline):
        """Solve the window of the trajectory ``y`` (T, 7); return its ``WindowOutcome``."""
        times = window.times
        Y, result = slsqp_window(self.problem, times, y[window.start], y[times],
                                 window.terminal)
        iterations = int(result.nit)
        if result.success:
            return WindowOutcome(Y, 'converged', '', iterations, iterations)
        status = 'iteration_limit' if result.status == 9 else 'converged'
        return WindowOutcome(Y, status, f'SLSQP {result.message}', iterations, iterations)
