"""Movement adaptation (paper Section IV-B): MPC maximising the reward as sequential QPs (OSQP).

Problem. Given the imitation mean ``y_D`` (T, 7) and variance ``var_D`` (T, 7), a scene and
reward weights, find ``y`` (T, 7) with ``y(0) = y_D(0)`` maximising ``f(y) = w . phi(y)``
(:mod:`coadapt_ros.rewards`) subject to joint limits, ``||E(y(t)) - O_k|| >= d_k`` for every
obstacle, the tool above the table plane, ``y(T-1) = y_D(T-1)``, (optionally) joint velocity
limits for a trajectory of ``duration`` seconds and (``whole_arm``) every link of the arm out
of the objects' bodies and above the table.

Dynamics and the state. The paper's ``z(t+1) = A z(t) + B a(t), y = C z`` with ``A = 0.9 I,
B = C = I`` (from Ghalamzan et al. 2015). Here the state is the deviation from the imitation,
``y(t) = y_D(t) + C z(t)``: ``z = 0`` is the imitation itself, and with no action the deviation
decays by A each step (A = 0.9 I is stable, so an adaptation relaxes back onto the
demonstrated movement). The actions are unbounded and the paper's reward does not price them,
so with B of full row rank and C invertible every output sequence is reachable and the optimum
over actions equals the optimum over outputs; the optimiser therefore works on ``y`` directly
(states eliminated, "condensed" form) and recovers ``a(t) = B^+ (z(t+1) - A z(t))`` for the
result. A enters through the zero-action rollout that seeds each new sample entering the MPC
window, ``z(t+1) = A z(t)``.

MPC (``mode='mpc'``). At sample i (y(0..i) fixed) the window ``i+1 .. i+L``, ``L = T_p``, is
optimised and its first ``step`` samples are kept; the next window starts from the shifted
solution (the zero-action rollout seeds the new samples) and the shifted OSQP duals. When fewer
than T_p samples would remain after the kept ones, the window is stretched to T-1 and carries
the terminal constraint; it is then kept whole, because the shrinking windows that would follow
re-solve tails of the same problem and, by the principle of optimality, return the same
samples. So the terminal constraint is always seen at least T_p samples ahead and the window
never shrinks below T_p. ``mode='whole'`` solves the single window 1 .. T-1 (one SQP over the
whole trajectory, same constraints and model).

The guide (``guide_samples``, beyond the paper). A window sees a body only once the body is
among its T_p samples; by then the arm may be on the side that costs a detour, and a window
presses against the body for many samples (or leaves the later windows no way to the goal).
So the MPC first solves the whole trajectory coarsely (the imitation resampled onto
``guide_samples`` samples, :func:`.driver.coarse_guide`); the windows then refine that plan:
their new samples are seeded by the zero-action rollout about the guide instead of the
imitation, and each window's last sample carries a cost-to-go model about the guide
(:meth:`.problem.Problem.tail_cost`), which makes the window meet a body on the side the
whole plan passes it. Every sample also keeps the goal within its velocity reach (the later
steps' bounds summed; :meth:`.problem.Problem._sample_limits`), a bound every feasible
trajectory keeps and which tells a window how far it may wander from the goal.

SQP per window (TrajOpt-style, :mod:`.sqp`). The iterate Y is linearised (:mod:`.iterate`):
obstacle constraints as ``n^T J dY + s >= d_k + margin - ||E - O_k||`` (n the unit vector from
the centre; the same feasible set as the paper's ``||E - O_k||^2 >= d_k^2``, better scaled,
and conservative in task space since the distance is convex in E), the table as ``J_z dY + s
>= h_min - E_z``, slacks ``s >= 0`` priced by an exact l1 penalty mu (raised tenfold while
violations remain), terminal ``|Y(T-1) + dY - y_D(T-1)| <= e`` priced by
``terminal_penalty`` (never falsely infeasible). The imitation and smoothness terms are exact
quadratics; the response terms get a convex Gauss-Newton model ``J^T [H_E]_+ J`` plus their
exact gradient; the active obstacle constraints add their (sphere) curvature weighted by the
previous multipliers, kept convex (:mod:`.qp`). A box trust region bounds dY; a step is
accepted if the exact l1 merit improves by at least ``accept_ratio`` of the predicted
improvement. Joint limits and velocity limits are linear and hard. Each window length has one
QP whose sparsity pattern is fixed (:mod:`.layout`); an MPC window's QP is solved by a few
active-set rounds from the previous QP's active set (or DAQP, ``window_qp_solver``), else by
OSQP, and the whole trajectory's QP (the guide, ``mode='whole'``, the fallback) by Clarabel's
interior-point method (or OSQP, ``whole_qp_solver``; :mod:`.qp_solvers`). After an accepted step
inside the trust region the confirming QP is skipped where the multipliers certify the
iterate (:mod:`.certificates`).

Whole arm (``whole_arm``, beyond the paper). Every collision sphere s of the arm
(:meth:`ArmKinematics.collision_spheres`) keeps ``||c_s(y) - O_k|| >= r_s + body_k`` from every
object and its bottom ``body_table_margin`` above the table. These are one more kind of row of
the window QP, the body rows: M slots per sample (``body_rows``), filled at each iterate with
the sphere-object and sphere-table pairs nearest to contact (gap below ``body_check_distance``;
at most ``BODY_PER_GROUP`` (3) spheres of one rigid body per object), each linearised like the
tool rows and l1-slacked (:meth:`.problem.Problem.body_slots`). A window none of whose
spheres is near uses the tool-only QP, unchanged; one whose iterate comes near switches to the
QP with body rows (same solver class, its own fixed pattern, the duals carried over). The
merit and the verification count every pair, so a step that pushes an unmodelled pair into
contact is judged by its true violation and the next QP models the pair.

Verification with exact FK (:mod:`.verification`: :func:`verify`, whole arm by
:func:`body_check`) comes before success is reported; :func:`endpoint_problems` names the
start and goal problems that leave no feasible trajectory.

Modules: :mod:`.config` (the settings), :mod:`.problem` (the window problem: cost, tool and
body rows), :mod:`.iterate` (a window's linearisation point and what is cached on it),
:mod:`.layout`, :mod:`.qp`, :mod:`.qp_solvers`, :mod:`.certificates`, :mod:`.sqp`,
:mod:`.slsqp` (the reference window solver), :mod:`.driver` (the one receding-horizon loop
and :func:`adapt`), :mod:`.results`, :mod:`.verification`.
"""

from coadapt_ros.adaptation.config import AdaptationConfig, MODES, STATUSES
from coadapt_ros.adaptation.driver import adapt
from coadapt_ros.adaptation.results import AdaptationResult
from coadapt_ros.adaptation.verification import (body_check, BodyCheck, endpoint_problems,
                                                 Verification, verify)

__all__ = ['AdaptationConfig', 'AdaptationResult', 'BodyCheck', 'MODES', 'STATUSES', 'adapt',
           'body_check', 'endpoint_problems', 'Verification', 'verify']
