"""Stance-planner timing, side by side with a direct-collocation baseline.

The problem (paper Sec. VI-B): take off from L = 0.6 m at rest (x = 0,
theta = 0) to the paper's take-off state for a 1 m CoM apex (targets.py:
5 deg, -9.91 deg/s, L0 = 0.79 m, Ldot = 3.41 m/s, zero CoM forward speed) at
T = 0.9 s, under |tau_w| <= 12 N m, |K dL| <= 200 N, L >= 0.42 m and a
non-negative ground normal force.

1. The QP pipeline (stance_planner.py): the first solve and the receding-
   horizon re-solves along the plan (every 40 ms from the planned state, with
   the horizon shrinking to 80 ms); median / 95th percentile of the total and
   of each step.
2. Drake DirectCollocation on the full nonlinear W-SLIP (eq. eom_wslip, as a
   SymbolicVectorSystem so it converts to AutoDiffXd), same horizon (fixed
   time steps), same input bounds, leg-length and normal-force constraints,
   initial state fixed, terminal (L, theta, Ldot, thetadot, xdot) fixed,
   running cost int (tau_w / 12)^2 + (dL / u_L_max)^2, ``--knots`` knots
   (default 41), cold start (straight-line state guess, zero inputs), SNOPT
   (``--solver ipopt`` for IPOPT).
3. The same DirectCollocation as a receding-horizon re-solve, like the QP's:
   every 40 ms from the state the previous solution predicts there, the
   horizon shrinking to 80 ms at the cold solve's time step, warm-started
   from the previous solution shifted. The speed-up is given against both.

Take-off error: each plan's inputs are played open loop through the full
stance model (scipy solve_ivp, rtol 1e-10) from the initial state; the error
is the 2-norm of (L [m], Ldot [m/s], theta [rad], thetadot [rad/s]) minus the
target at T. The plans' own terminal errors are printed too.

Not a test. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from pydrake.planning import DirectCollocation
from pydrake.solvers import IpoptSolver, SnoptSolver
from pydrake.symbolic import Variable, cos, sin
from pydrake.systems.primitives import SymbolicVectorSystem
from pydrake.trajectories import PiecewisePolynomial
from scipy.integrate import solve_ivp

from wslip_drake.wslip.model import WslipParams, stance_accelerations
from wslip_drake.wslip.plans import STEP_NAMES, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerConfig
from wslip_drake.wslip.targets import takeoff_target

P = WslipParams()
REST = np.array([0.0, P.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])


def _symbolic_wslip(p: WslipParams):
    """Eq. (eom_wslip) as a SymbolicVectorSystem; state (x, L, th, xd, Ld, thd), u (tau_w, dL)."""
    x, L, th, xd, Ld, thd = (Variable(n) for n in ("x", "L", "th", "xd", "Ld", "thd"))
    tau, dL = Variable("tau_w"), Variable("dL")
    s, c = sin(th), cos(th)
    H = [[p.M, p.m_b * s, p.m_b * L * c], [p.m_b * s, p.m_b, 0.0],
         [p.m_b * L * c, 0.0, p.m_b * L * L]]
    Cv = [2 * p.m_b * Ld * thd * c - p.m_b * L * thd**2 * s,
          -p.m_b * L * thd**2 + p.m_b * p.g * c - p.K * (p.L0 - L),
          2 * p.m_b * L * Ld * thd - p.m_b * p.g * L * s]
    rhs = [tau / p.wheel_radius - Cv[0], p.K * dL - Cv[1], -tau - Cv[2]]
    # H^-1 rhs by Cramer's rule (H is symmetric, 3x3).
    det = (H[0][0] * (H[1][1] * H[2][2] - H[1][2] * H[2][1])
           - H[0][1] * (H[1][0] * H[2][2] - H[1][2] * H[2][0])
           + H[0][2] * (H[1][0] * H[2][1] - H[1][1] * H[2][0]))

    def col_replaced(j):
        return [[rhs[i] if k == j else H[i][k] for k in range(3)] for i in range(3)]

    def det3(A):
        return (A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1])
                - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0])
                + A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]))

    qdd = [det3(col_replaced(j)) / det for j in range(3)]
    state = [x, L, th, xd, Ld, thd]
    system = SymbolicVectorSystem(state=state, input=[tau, dL],
                                  dynamics=[xd, Ld, thd, *qdd])
    # Ground normal force N = M g + m_b d^2/dt^2 (L cos th), in (state, input).
    normal = p.M * p.g + p.m_b * (qdd[1] * c - 2 * Ld * thd * s - L * qdd[2] * s
                                  - L * thd**2 * c)
    return system, state, [tau, dL], normal


def _rollout(inputs, T, y0):
    """Open-loop full stance model (x, L, th, xd, Ld, thd) under inputs(t)."""
    def rhs(t, y):
        return np.concatenate([y[3:], stance_accelerations(P, y[:3], y[3:], inputs(t))])

    sol = solve_ivp(rhs, (0.0, T), y0, rtol=1e-10, atol=1e-10, max_step=T / 200)
    return sol.y[:, -1]


def _takeoff_error(y_end, target: StanceTarget) -> float:
    e = np.array([y_end[1] - target.L, y_end[4] - target.Ld, y_end[2] - target.theta,
                  y_end[5] - target.thetad])
    return float(np.linalg.norm(e))


def bench_qp(planner: StancePlanner, target: StanceTarget, repeats: int):
    first = planner.plan(0.0, REST, target)
    # Receding-horizon problems along the plan (the states the 25 Hz loop sees).
    cfg = planner.config
    ticks = np.arange(0.0, target.t_end - cfg.min_remaining_horizon + 1e-9, cfg.replan_period)
    problems = [(t, first.state(t), tuple(first.accelerations(t)[1:])) for t in ticks]
    for _ in range(20):  # warm-up
        planner.plan(0.0, REST, target)
    totals, steps = [], {k: [] for k in STEP_NAMES}
    for _ in range(repeats):
        for t, s, acc in problems:
            tic = time.perf_counter()
            plan = planner.plan(t, s, target, None if t == 0.0 else acc)
            totals.append(1e3 * (time.perf_counter() - tic))
            for k in STEP_NAMES:
                steps[k].append(plan.diagnostics.step_ms[k])
    return first, np.array(totals), {k: np.array(v) for k, v in steps.items()}, len(problems)


def _dircol_solver(solver_name: str):
    solver = SnoptSolver() if solver_name == "snopt" else IpoptSolver()
    return solver if solver.available() else IpoptSolver()


def solve_dircol(sym, target: StanceTarget, x0, T: float, knots: int, solver, min_leg: float,
                 guess=None):
    """DirectCollocation from the state x0 (x, L, th, xd, Ld, thd) over the
    horizon T (fixed steps) to the target's terminal state. ``guess``:
    (input, state) trajectories on [0, T] to start from (None: a straight
    line between x0 and the target, zero inputs). Returns (result, build ms,
    solve ms, input trajectory, state trajectory), time from 0."""
    system, state_vars, input_vars, normal = sym
    context = system.CreateDefaultContext()
    h = T / (knots - 1)
    tic_build = time.perf_counter()
    dircol = DirectCollocation(system, context, num_time_samples=knots,
                               minimum_time_step=h, maximum_time_step=h)
    prog = dircol.prog()
    u = dircol.input()
    xs = dircol.state()
    dircol.AddConstraintToAllKnotPoints(u[0] <= P.wheel_torque_max)
    dircol.AddConstraintToAllKnotPoints(-u[0] <= P.wheel_torque_max)
    dircol.AddConstraintToAllKnotPoints(u[1] <= P.u_L_max)
    dircol.AddConstraintToAllKnotPoints(-u[1] <= P.u_L_max)
    dircol.AddConstraintToAllKnotPoints(xs[1] >= min_leg)
    dircol.AddConstraintToAllKnotPoints(xs[2] <= math.radians(60))
    dircol.AddConstraintToAllKnotPoints(-xs[2] <= math.radians(60))
    # Normal force in terms of the knot's state and input.
    sub = dict(zip([*state_vars, *input_vars], [*xs, *u], strict=True))
    dircol.AddConstraintToAllKnotPoints(normal.Substitute(sub) >= 0.0)
    prog.AddBoundingBoxConstraint(x0, x0, dircol.initial_state())
    xf = dircol.final_state()
    for i, v in ((1, target.L), (2, target.theta), (3, target.v), (4, target.Ld),
                 (5, target.thetad)):
        prog.AddBoundingBoxConstraint(v, v, xf[i])
    dircol.AddRunningCost((u[0] / P.wheel_torque_max) ** 2 + (u[1] / P.u_L_max) ** 2)
    if guess is None:
        xT = np.array([x0[0], target.L, target.theta, target.v, target.Ld, target.thetad])
        guess = (PiecewisePolynomial(),
                 PiecewisePolynomial.FirstOrderHold([0.0, T], np.column_stack([x0, xT])))
    dircol.SetInitialTrajectory(*guess)
    build_ms = 1e3 * (time.perf_counter() - tic_build)
    tic = time.perf_counter()
    result = solver.Solve(prog)
    solve_ms = 1e3 * (time.perf_counter() - tic)
    return (result, build_ms, solve_ms, dircol.ReconstructInputTrajectory(result),
            dircol.ReconstructStateTrajectory(result))


def _shifted(traj, t0: float, T: float, n: int = 41):
    """``traj`` on [t0, t0 + T] as a first-order hold on [0, T] (n samples)."""
    ts = np.linspace(0.0, T, n)
    return PiecewisePolynomial.FirstOrderHold(
        ts, np.column_stack([traj.value(t0 + t)[:, 0] for t in ts]))


def bench_dircol_warm(sym, target: StanceTarget, u_traj, x_traj, knots: int, solver,
                      min_leg: float, replan_period: float, min_remaining: float):
    """Receding-horizon DirectCollocation re-solves, as the QP's: every
    ``replan_period`` from the state the previous solution predicts there,
    the horizon shrinking to ``min_remaining``, the same time step as the
    cold solve, warm-started from the previous solution shifted. Returns the
    solve times [ms] and how many succeeded."""
    h = target.t_end / (knots - 1)
    times, ok = [], 0
    t = replan_period
    while t <= target.t_end - min_remaining + 1e-9:
        T = target.t_end - t
        n = max(2, int(round(T / h)) + 1)
        x0 = x_traj.value(replan_period)[:, 0]  # the previous solution, one period on
        guess = (_shifted(u_traj, replan_period, T), _shifted(x_traj, replan_period, T))
        result, _, solve_ms, u_new, x_new = solve_dircol(sym, target, x0, T, n, solver,
                                                         min_leg, guess)
        times.append(solve_ms)
        if result.is_success():
            ok += 1
            u_traj, x_traj = u_new, x_new
        else:  # keep shifting the last good solution
            u_traj, x_traj = _shifted(u_traj, replan_period, T), _shifted(x_traj,
                                                                          replan_period, T)
        t += replan_period
    return np.array(times), ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15,
                    help="passes over the receding-horizon problems (default 15)")
    ap.add_argument("--knots", type=int, default=41, help="DirectCollocation knots")
    ap.add_argument("--solver", choices=("snopt", "ipopt"), default="snopt")
    ap.add_argument("--dircol-repeats", type=int, default=3)
    args = ap.parse_args()

    cfg = StancePlannerConfig()
    planner = StancePlanner(P, cfg)
    target = takeoff_target(P, 1.0, 0.0, 0.9)
    first, totals, steps, n_problems = bench_qp(planner, target, args.repeats)
    med, p95 = float(np.median(totals)), float(np.percentile(totals, 95))
    print(f"QP pipeline: {totals.size} solves ({n_problems} receding-horizon problems x "
          f"{args.repeats}); N = {cfg.degree}, leg ref degree {cfg.leg_ref_degree}, "
          f"{cfg.n_integration_steps} RK4 steps")
    print(f"  replan total: median {med:.3f} ms, p95 {p95:.3f} ms")
    for k in STEP_NAMES:
        print(f"    {k:10s} median {np.median(steps[k]):.4f} ms  p95 "
              f"{np.percentile(steps[k], 95):.4f} ms")
    d = first.diagnostics
    print(f"  first plan: success={d.success} max|tau_w|={d.max_wheel_torque:.2f} N m "
          f"max|K dL|={d.max_leg_force:.1f} N min N={d.min_normal_force:.1f} N "
          f"terminal error (L, Ld, th, thd, v)={np.round(d.terminal_error[[0, 1, 3, 4, 6]], 6)}")
    y0 = REST[[0, 2, 3, 4, 6, 7]]
    qp_end = _rollout(first.inputs, target.t_end, y0)
    qp_err = _takeoff_error(qp_end, target)
    print(f"  open-loop rollout take-off error: {qp_err:.3e}")

    sym = _symbolic_wslip(P)
    solver = _dircol_solver(args.solver)
    name = solver.solver_id().name()
    times, result = [], None
    for _ in range(args.dircol_repeats):
        result, build_ms, solve_ms, u_traj, x_traj = solve_dircol(
            sym, target, y0, target.t_end, args.knots, solver, cfg.min_leg_length)
        times.append(solve_ms)
    dircol_ms = float(np.median(times))
    print(f"DirectCollocation ({name}, {args.knots} knots, cold start): success="
          f"{result.is_success()} ({result.get_solution_result()}), solve median "
          f"{dircol_ms:.1f} ms over {len(times)} (build {build_ms:.1f} ms)")
    xT = x_traj.value(target.t_end)[:, 0]
    plan_err = _takeoff_error(xT, target)
    dc_end = _rollout(lambda t: u_traj.value(min(max(t, 0.0), target.t_end))[:, 0],
                      target.t_end, y0)
    dc_err = _takeoff_error(dc_end, target)
    u_max = np.max(np.abs(np.column_stack([u_traj.value(t)[:, 0] for t in
                                           np.linspace(0, target.t_end, 200)])), axis=1)
    print(f"  planned terminal error {plan_err:.3e}; open-loop rollout take-off error "
          f"{dc_err:.3e}; max|tau_w|={u_max[0]:.2f} N m max|K dL|={P.K * u_max[1]:.1f} N")
    warm, warm_ok = bench_dircol_warm(sym, target, u_traj, x_traj, args.knots, solver,
                                      cfg.min_leg_length, cfg.replan_period,
                                      cfg.min_remaining_horizon)
    warm_ms = float(np.median(warm))
    print(f"DirectCollocation receding-horizon re-solves, warm-started (the previous "
          f"solution shifted): {len(warm)} re-solves, {warm_ok} succeeded, median "
          f"{warm_ms:.1f} ms, p95 {np.percentile(warm, 95):.1f} ms")
    speedup = dircol_ms / med
    print(f"speedup (dircol solve / QP replan median): {speedup:.0f}x; against the warm "
          f"dircol re-solve: {warm_ms / med:.0f}x")
    print(json.dumps({
        "replan_median_ms": round(med, 4),
        "replan_p95_ms": round(p95, 4),
        "step_median_ms": {k: round(float(np.median(v)), 4) for k, v in steps.items()},
        "dircol_ms": round(dircol_ms, 2),
        "dircol_solver": name,
        "dircol_knots": args.knots,
        "dircol_success": bool(result.is_success()),
        "speedup": round(speedup, 1),
        "dircol_warm_replan_ms": round(warm_ms, 2),
        "dircol_warm_replans": len(warm),
        "dircol_warm_successes": warm_ok,
        "speedup_vs_warm": round(warm_ms / med, 1),
        "qp_takeoff_error": qp_err,
        "dircol_takeoff_error": dc_err,
        "qp_plan_terminal_error": float(np.linalg.norm(d.terminal_error[[0, 1, 3, 4]])),
        "dircol_plan_terminal_error": plan_err,
    }))


if __name__ == "__main__":
    main()
