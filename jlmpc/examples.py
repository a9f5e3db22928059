"""The thesis' example problems, in one place, for the experiments, benchmarks and tests.

Chapter 3-4 (linear):
  `double_integrator()`                     x+ = [[1, 1], [0, 1]] x + [0, 1]' u (3.3.1, 4.25b)
  `clqr_problem()`, `CLQR_START`            the constrained LQR (4.25), x_S = [-15, 1]
  `clqr_first_trajectory(...)`              iteration 0 of Section 4.6.1 (a cautious MPC)
  `clqr_optimum(...)`                       the CLQR optimum, independently of the LMPC (DARE)
Chapter 4 (nonlinear), Section 4.6.2:
  `dubins_task(...)`, `dubins_first_trajectory(...)`   the minimum-time Dubins car (4.26)
Chapter 5, Section 5.6 (minimum-time problems, `jlmpc.timevarying`):
  `dubins_obstacle()`, `tv_dubins_first_trajectory(...)`    5.6.1 (the same car as 4.6.2)
  `min_time_double_integrator(...)`, `..._first_trajectory` 5.6.2, (5.25)
  `dubins_racing(...)`, `racing_first_trajectory(...)`      5.6.3, (5.26)-(5.27)
Chapter 6, Section 6.6.1:
  `robust_double_integrator(...)`           (6.26) as a `RobustProblem`
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.costs import quadratic_cost
from jlmpc.learning import LinearProblem, Trajectory, run_closed_loop
from jlmpc.nlp.dubins import (
    dubins_reachable,
    dubins_reachable_many,
    dubins_step,
    ellipse_violation,
)
from jlmpc.policies import MPC
from jlmpc.policies.local_lmpc import NonlinearTask
from jlmpc.robust.iteration import RobustProblem, robust_problem
from jlmpc.sets import box
from jlmpc.solvers import Status, solve_qp, usable
from jlmpc.systems import LinearSystem, linear_system
from jlmpc.terminals import TerminalSet
from jlmpc.timevarying.goal import box_goal, point_goal
from jlmpc.timevarying.problem import MinTimeProblem

__all__ = [
    "CLQR_START", "DATABASED_START", "DATABASED_STARTS", "DUBINS_GOAL", "DUBINS_OBSTACLE",
    "RACING_R", "ROBUST_U_BOUND", "ROBUST_W_BOUND", "ROBUST_X_BOUND", "clqr_first_trajectory",
    "clqr_optimum", "clqr_problem", "clqr_trajectory", "dare_tail_optimum", "databased_problem",
    "double_integrator",
    "dubins_first_trajectory", "dubins_obstacle",
    "dubins_racing", "dubins_task", "min_time_double_integrator",
    "min_time_double_integrator_first_trajectory", "racing_first_trajectory",
    "robust_double_integrator", "tv_dubins_first_trajectory",
]

INF = float("inf")

# ----------------------------------------------------------------------------- Ch. 3-4

CLQR_START = np.array([-15.0, 1.0])   # Section 4.6.1 (the authors' code starts at [-15, 0])


def double_integrator() -> LinearSystem:
    """x+ = [[1, 1], [0, 1]] x + [0, 1]' u (3.3.1, 4.25b, 6.26)."""
    return linear_system(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))


def clqr_problem() -> LinearProblem:
    """CLQR (4.25): h = |x|^2 + |u|^2, |x|_inf <= 15, |u| <= 5, x_F = 0."""
    return LinearProblem(double_integrator(), quadratic_cost(np.eye(2), np.eye(1)),
                         box(-15.0, 15.0, dim=2), box(-5.0, 5.0, dim=1))


def clqr_first_trajectory(problem: LinearProblem, x0=CLQR_START, N: int = 10,
                          q_scale: float = 0.01, goal_tol: float = 1e-8) -> Trajectory:
    """Iteration 0 of Section 4.6.1: an MPC with the terminal constraint x_N = 0 (recursively
    feasible) and a deliberately low state weight q_scale * Q, run to the goal. Mirrors the
    authors' code (an FTOCP with 0.01 Q, N = 10)."""
    cost = quadratic_cost(q_scale * np.asarray(problem.cost.Q), problem.cost.R)
    mpc = MPC(problem.system, cost, problem.state_set, problem.input_set, N,
              TerminalSet(box(0.0, 0.0, dim=problem.system.n)))
    traj, _, failure = run_closed_loop(mpc.host("clarabel").solve, problem, x0, goal_tol, 500)
    if failure:
        raise RuntimeError(f"clqr_first_trajectory: {failure}")
    return traj


def dare_tail_optimum(system: LinearSystem, cost, X, U, N: int, qp_of, where: str) -> dict:
    """The infinite-horizon optimum of a constrained LQR, independently of any LMPC: the
    horizon-N QP with the unconstrained LQR cost-to-go x'P x (DARE) as terminal cost, solved by
    Clarabel; exact when the constraints are inactive after step N, checked by also solving
    with horizon 2N and with the terminal constraint x_N = 0 (an upper bound). qp_of(mpc) ->
    ((P, q, A, l, u), layout): the QP of each `MPC` (e.g. `mpc.qp(x0)`). Returns
    {"dare_terminal", "dare_terminal_2N", "zero_terminal"} and the first's states "x" [N+1, n]
    and inputs "u" [N, m]."""
    import scipy.linalg

    A, B = np.asarray(system.A), np.asarray(system.B)
    P = scipy.linalg.solve_discrete_are(A, B, np.asarray(cost.Q), np.asarray(cost.R))
    n = system.n
    out = {}
    for name, terminal, horizon in (
            ("dare_terminal", TerminalSet(box(-np.inf, np.inf, dim=n), P), N),
            ("dare_terminal_2N", TerminalSet(box(-np.inf, np.inf, dim=n), P), 2 * N),
            ("zero_terminal", TerminalSet(box(0.0, 0.0, dim=n)), N)):
        qp, lay = qp_of(MPC(system, cost, X, U, horizon, terminal))
        res = solve_qp(*qp, backend="clarabel")
        if not usable(res.status):
            raise RuntimeError(f"{where} ({name}): status {Status(res.status).name}")
        out[name] = float(res.obj)
        if name == "dare_terminal":
            out["x"] = np.asarray(lay.states(res.x))
            out["u"] = np.asarray(lay.inputs(res.x))
    return out


def clqr_optimum(problem: LinearProblem, x0=CLQR_START, N: int = 100) -> dict:
    """The infinite-horizon optimum of (4.25) (`dare_tail_optimum` from x0)."""
    return dare_tail_optimum(problem.system, problem.cost, problem.state_set,
                             problem.input_set, N, lambda mpc: mpc.qp(np.asarray(x0), host=True),
                             "clqr_optimum")


# ----------------------------------------------------------------------------- Ch. 10

DATABASED_START = np.array([-1.0, 3.0])        # (10.18)
#: the 10 initial states of Table 10.1 ("randomly picked inside CS^M"), as printed
DATABASED_STARTS = np.array([
    [2.9033, 1.2959], [3.9495, 0.3921], [3.3673, 0.8315], [3.4349, 0.7243], [3.9253, 0.0874],
    [3.1189, 0.9013], [3.8963, 0.1645], [2.5449, 1.0898], [3.4751, 0.6212], [2.5770, 1.1763]])


def databased_problem() -> LinearProblem:
    """The CLQR (10.18): h = |x|^2 + |u|^2, |x|_inf <= 10, |u| <= 1, x_F = 0."""
    return LinearProblem(double_integrator(), quadratic_cost(np.eye(2), np.eye(1)),
                         box(-10.0, 10.0, dim=2), box(-1.0, 1.0, dim=1))


def clqr_trajectory(problem: LinearProblem, x0, N: int = 100, eps: float = 1e-10):
    """The optimal trajectory (10.19) of a CLQR from x0 (`clqr_optimum`'s horizon-N QP with
    the DARE terminal cost), cut at the first T with |x_T|^2 <= eps, with the terminal input
    u_T = 0 (Assumption 17). Returns (x [T+1, n], u [T, m], the optimal cost); raises if
    |x|^2 does not reach eps within N steps."""
    opt = clqr_optimum(problem, x0, N)
    x, u = np.asarray(opt["x"]), np.asarray(opt["u"])
    small = np.nonzero(np.sum(x ** 2, axis=1) <= eps)[0]
    if small.size == 0:
        raise RuntimeError(f"clqr_trajectory: |x|^2 > {eps:g} after {N} steps; raise N")
    T = int(small[0])
    return x[: T + 1], u[:T], opt["dare_terminal"]


# ----------------------------------------------------------------------------- Ch. 4 Dubins

DUBINS_GOAL = np.array([54.0, 0.0, 0.0])
DUBINS_OBSTACLE = (27.0, -1.0, 8.0, 6.0)      # (4.26c): centre (27, -1), semi-axes (8, 6)
DUBINS_THETA_MAX = float(np.pi / 2)
DUBINS_A_MAX = 1.0


def dubins_task(goal_tol: float = 1e-6, reg: float = 0.0,
                progress: float = 0.0) -> NonlinearTask:
    """(4.26): x_F = [54, 0, 0], the obstacle (27, -1) with semi-axes (8, 6), |theta| <= pi/2,
    |a| <= 1, minimum time. `reg`, `progress`: the tie-breakers of `NonlinearTask`."""
    obs = np.asarray(DUBINS_OBSTACLE)
    return NonlinearTask(
        dynamics=dubins_step, n=3, m=2, goal=DUBINS_GOAL.copy(),
        u_lb=np.array([-DUBINS_THETA_MAX, -DUBINS_A_MAX]),
        u_ub=np.array([DUBINS_THETA_MAX, DUBINS_A_MAX]),
        state_ineq=lambda x, p: ellipse_violation(x, obs), minimum_time=True,
        goal_tol=goal_tol, reg=reg, progress=progress,
        reachable=partial(dubins_reachable, a_lb=-DUBINS_A_MAX, a_ub=DUBINS_A_MAX),
        reachable_many=partial(dubins_reachable_many, a_lb=-DUBINS_A_MAX, a_ub=DUBINS_A_MAX))


def dubins_first_trajectory(steps: int = 39, ramp: int = 3, step=None):
    """Iteration 0 of Section 4.6.2 (Assumption 1), hand-made: full acceleration for `ramp`
    steps, cruise, full braking for the last `ramp` steps; heading +theta until half of the
    travelled distance, then -theta, so y returns to 0; theta = arccos(54 / distance). Only
    step counts whose half distance falls on a step boundary close exactly (39 does).
    `step(x [3], u [2]) -> x+`: (4.26b), by default `dubins_step` compiled; a caller that
    has a `dubins_task` passes its `step_host` (the same values, one compilation less).
    Returns (x [steps+1, 3], u [steps, 2])."""
    a = np.zeros(steps)
    a[:ramp], a[-ramp:] = 1.0, -1.0
    v = np.concatenate([[0.0], np.cumsum(a)])[:-1]          # speed before each input
    dist = np.cumsum(v)
    total = dist[-1]
    goal = DUBINS_GOAL
    if total < goal[0]:
        raise ValueError(f"dubins_first_trajectory: {steps} steps travel only {total}, need "
                         f"{goal[0]}")
    before = np.concatenate([[0.0], dist[:-1]])
    if not np.any(np.isclose(dist, total / 2)):
        raise ValueError(f"dubins_first_trajectory: with {steps} steps the half distance does "
                         f"not fall on a step boundary; use e.g. 39")
    theta = np.arccos(goal[0] / total)
    u = np.stack([np.where(before < total / 2 - 1e-9, theta, -theta), a], axis=1)
    step = jax.jit(dubins_step) if step is None else step   # compiled, not op by op
    x = [np.zeros(3)]
    for t in range(steps):
        x.append(np.asarray(step(x[-1], u[t])))
    x = np.array(x)
    x[-1] = np.where(np.abs(x[-1] - goal) < 1e-9, goal, x[-1])   # round-off at the goal
    return x, u


# ----------------------------------------------------------------------------- Ch. 5

def _outside_ellipse(x):
    """X = {ineq(x) >= 0}: the toolkit's (4.26c) `ellipse_violation` (<= 0 outside), negated."""
    return -ellipse_violation(x, DUBINS_OBSTACLE)


def dubins_obstacle() -> MinTimeProblem:
    """Section 5.6.1 (and 4.6.2): the Dubins car (4.26b) of `jlmpc.nlp.dubins` with the
    obstacle (4.26c), as a minimum-time problem: x = [x, y, v], u = [theta, a], unit time
    step, |theta| <= pi/2, |a| <= 1, x_F = [54, 0, 0]; the reachability bound of (4.26b)
    (`dubins_reachable_many`) rules out the terminal candidates no input sequence reaches."""
    return MinTimeProblem(f=dubins_step, n=3, m=2, u_lo=(-np.pi / 2, -1.0), u_hi=(np.pi / 2, 1.0),
                          x_lo=(-INF, -INF, -INF), x_hi=(INF, INF, INF),
                          goal=point_goal(jnp.asarray(DUBINS_GOAL)), x_start=(0.0, 0.0, 0.0),
                          ineq=_outside_ellipse, name="dubins-obstacle",
                          reachable=partial(dubins_reachable_many, a_lb=-1.0, a_ub=1.0))


def tv_dubins_first_trajectory(problem: MinTimeProblem, steps: int = 39,
                               angle: float = np.pi / 3):
    """Section 5.6.1's hand-made feasible trajectory (the authors' recipe, re-implemented):
    accelerate at a = 1 for 3 steps, head at +angle for the first half and -angle for the
    second (heading 0 at step 0), decelerate at a = -1 for the last 3 steps: 39 steps to
    [54, 0, 0]. (Section 4.6.2's iteration 0, `dubins_first_trajectory`, is another
    39-step trajectory: its heading is arccos(54 / distance) from step 0.)"""
    u = np.zeros((steps, 2))
    u[:3, 1] = 1.0
    u[steps - 3:, 1] = -1.0
    half = (steps + 1) // 2
    u[1:half, 0] = angle
    u[half:, 0] = -angle
    return _simulate(problem, u), u


def min_time_double_integrator(v_max: float = 4.0, dt: float = 0.5) -> MinTimeProblem:
    """(5.25); v_max and dt are not given in the thesis: the defaults v_max = 4, dt = 0.5 are
    those of the authors' code (NonlinearLMPC/NonlinearDoubleIntegrator_ConvexSafeSet/
    FTOCP.py), see docs/TIME_VARYING.md."""
    def f(x, u):
        return jnp.stack([x[0] + x[1] * dt, x[1] + (1.0 - x[1] ** 2 / v_max**2) * u[0] * dt])

    return MinTimeProblem(f=f, n=2, m=1, u_lo=(-1.0,), u_hi=(1.0,), x_lo=(-INF, 0.0),
                          x_hi=(INF, v_max), goal=point_goal(jnp.array([0.0, 0.0])),
                          x_start=(-10.0, 0.0), name=f"double-integrator(v_max={v_max}, dt={dt})")


def min_time_double_integrator_first_trajectory(problem: MinTimeProblem, dt: float = 0.5,
                                                v_max: float = 4.0, a0: float = 0.5):
    """The handcrafted policy of Section 5.6.2 (the authors' recipe): accelerate with a0
    once, coast, and brake exactly to rest at x = 0 (the coasting speed divides the
    distance: dt * v = a0 * dt^2 * (1 - 0) is a power of two here, so x hits -dt*v exactly)."""
    x = [np.asarray(problem.x_start, float)]
    u = []
    x.append(problem.step_np(x[-1], [a0]))
    u.append([a0])
    while True:
        p, v = x[-1]
        if abs(p + dt * v) <= 1e-12:
            a = -v / (dt * (1.0 - v**2 / v_max**2))
            u.append([a])
            x.append(problem.step_np(x[-1], [a]))
            break
        u.append([0.0])
        x.append(problem.step_np(x[-1], [0.0]))
        if len(x) > 10000:
            raise RuntimeError("min_time_double_integrator_first_trajectory: did not reach x_F")
    xs = np.array(x)
    xs[-1] = np.where(np.abs(xs[-1]) < 1e-12, 0.0, xs[-1])
    return xs, np.array(u)


RACING_R = 10.0


def dubins_racing(dt: float = 0.5, e_max: float = 2.0, R: float = RACING_R,
                  s_finish: float = 18.1875, delta_s: float = 0.5) -> MinTimeProblem:
    """(5.26)-(5.27): a curve of radius R = 10, gamma(s) = s / R, dt = 0.5, |e| <= 2,
    |theta| <= 2, |a| <= 1, v >= 0; X_F from the first trajectory's end s_f: s in
    [s_f, s_f + 0.5], |e| <= 2, v = 0 (s_f = 18.1875, the thesis' 18.19)."""
    def f(x, u):
        s, e, v = x[0], x[1], x[2]
        th = u[0] - s / R                 # theta - gamma(s), gamma(s) = s / R
        return jnp.stack([s + dt * v * jnp.cos(th) / (1.0 - e / R),
                          e + dt * v * jnp.sin(th), v + dt * u[1]])

    goal = box_goal(jnp.array([s_finish, -e_max, 0.0]), jnp.array([s_finish + delta_s, e_max, 0.0]))
    return MinTimeProblem(f=f, n=3, m=2, u_lo=(-2.0, -1.0), u_hi=(2.0, 1.0),
                          x_lo=(-INF, -e_max, 0.0), x_hi=(INF, e_max, INF), goal=goal,
                          x_start=(0.0, 0.0, 0.0), name="dubins-racing")


def racing_first_trajectory(problem: MinTimeProblem, steps: int = 100, R: float = RACING_R,
                            a: float = 0.25):
    """Section 5.6.3: theta_t = gamma(s_t) (the system is then linear), acceleration a for
    the first 3 steps, 0, then -a for the last 3: 100 steps to s = 18.1875, e = 0, v = 0."""
    x = [np.asarray(problem.x_start, float)]
    u = []
    for k in range(steps):
        acc = a if k < 3 else (-a if k >= steps - 3 else 0.0)
        uk = [x[-1][0] / R, acc]
        u.append(uk)
        x.append(problem.step_np(x[-1], uk))
    return np.array(x), np.array(u)


def _simulate(problem, u):
    x = [np.asarray(problem.x_start, float)]
    for uk in u:
        x.append(problem.step_np(x[-1], uk))
    return np.array(x)


# ----------------------------------------------------------------------------- Ch. 6

ROBUST_W_BOUND = 0.1
ROBUST_X_BOUND = 10.0
ROBUST_U_BOUND = 1.0


def robust_double_integrator(N: int = 3, w_x: float = 1.0, w_u: float = 1.0,
                             mrpi_epsilon: float = 1e-3) -> RobustProblem:
    """Section 6.6.1's example (6.26) as a `RobustProblem` with horizon N (the thesis: 3):
    the double integrator with |w|_inf <= 0.1 uniform, |x|_inf <= 10, |u| <= 1, O the mRPI of
    the LQR gain for Q = I, R = 1, h = w_x |x|_O + w_u |u|_KO."""
    sys = double_integrator()
    return robust_problem(np.asarray(sys.A), np.asarray(sys.B),
                          box(-ROBUST_W_BOUND, ROBUST_W_BOUND, dim=2),
                          box(-ROBUST_X_BOUND, ROBUST_X_BOUND, dim=2),
                          box(-ROBUST_U_BOUND, ROBUST_U_BOUND, dim=1), N, np.eye(2), np.eye(1),
                          w_x, w_u, mrpi_epsilon)
