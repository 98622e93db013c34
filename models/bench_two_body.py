"""Benchmark of the floating base's transcription options (bench contract: ``run(*, quick=False)
-> list[dict]``, tables with ``title``, ``columns``, ``rows``, ``notes``).

One Hermite-Simpson element as the planner's transcription builds it (the state at the interval's
start, midpoint and end, the twist rate as an algebraic variable at each, the torque linear
between the two knots; Simpson and Hermite defects, the dynamics residual at the midpoint and
the end), with the interface load at those two points as the one path limit the base changes
(the limits on leg lengths, rates, cones and the singularity measure are the same in every
variant and are left out). Variants:

* ``fixed``: today's model, state (q, w) 12, twist rate 6, residual 6;
* ``(a) full``: state (q, w, nu) 18, algebraic (wdot, nu_dot) 12, residual 12
  (:func:`models.two_body.two_body_residual`);
* ``(a') full, nu_dot explicit``: state 18, algebraic wdot 6, residual 6, nu_dot from
  :func:`models.two_body.base_acceleration`;
* ``(b) momentum``: state (q, w, H_B) 15 with P = 0 (the stack's centre-of-mass frame), algebraic
  wdot 6, residual 6 (:func:`models.two_body.momentum_form`), dH_B/dt = H_B x Omega.

For each, the element's constraints E, their Jacobian JE and the Hessian of the Lagrangian HE
(upper triangle), as SX Functions, with and without CasADi's common-subexpression elimination
(``ca.cse``) of the constraint expressions: their instruction counts and the SX virtual machine's
time per element, the median over repeats of a call mapped over many elements.

:func:`capture_study` (not part of :func:`run`: about 20 s) solves one capture with these
elements end to end (Ipopt, CasADi's own derivatives of the mapped elements, nothing compiled),
so that the growth of Ipopt's own work per iteration (the KKT systems) shows beside that of the
evaluations.
"""
from __future__ import annotations

import logging
import os
import platform
import statistics
import time
import timeit
from typing import Callable

import casadi as ca
import numpy as np

from . import dynamics as dyn
from . import kinematics as kin
from . import two_body as tb
from .base import BASE_SIZE, Base
from .params import Params, default
from .payload import PAYLOAD_SIZE, payload_vector

__all__ = ["run", "element", "capture_study", "VARIANTS"]

log = logging.getLogger(__name__)

VARIANTS = ("fixed", "(a) full", "(a') full, nu_dot explicit", "(b) momentum")

# Timing: elements per mapped call, repeats (full / quick). 20 x 200 = 4000 element evaluations
# per figure in a full run; the median over the repeats of the mean per element.
_MAPPED = 200
_REPEATS = {False: 20, True: 5}
_TAUS = (0.0, 0.5, 1.0)  # Hermite-Simpson: start, midpoint, end of the interval

# The evaluated element: near home, moving, a 12 t payload 3 m ahead, a 26 t base 4 m behind.
_PAYLOAD = (12000.0, (24000.0, 48000.0, 48000.0), (3.0, 0.1, 0.0))  # kg, kg m^2, m
_BASE = Base(mass=26000.0, inertia=[1.1e5, 1.6e5, 1.7e5], com=[-4.0, 0.3, -0.2])


def _point(p: Params, variant: str, x, a, tau, pl, b):
    """(xdot, residual, interface load) at one point of the variant."""
    q, w = x[0:6], x[6:12]
    if variant == "fixed":
        xdot = ca.vertcat(kin.pose_rate(q, w), a)
        return xdot, dyn.dynamics_residual(p, q, w, a, tau, ca.DM.zeros(6), pl), dyn.interface_load(p, q, w, a, pl)
    if variant == "(b) momentum":
        h = ca.vertcat(ca.DM.zeros(3), x[12:15])
        r, nu, nu_dot = tb.momentum_form(p, q, w, a, h, tau, pl, b)
        xdot = ca.vertcat(kin.pose_rate(q, w), a, ca.cross(x[12:15], nu[3:6]))
        return xdot, r, tb.interface_load_absolute(p, q, w, a, nu, nu_dot, pl)
    nu = x[12:18]
    if variant == "(a) full":
        wdot, nu_dot = a[0:6], a[6:12]
        r = tb.two_body_residual(p, q, w, wdot, nu, nu_dot, tau, pl, b)
    else:  # (a'): nu_dot explicit, the ring's six equations (the legs' wrench built once)
        wdot = a
        W = tb.leg_wrench(p, q, w, wdot, tau)
        nu_dot = tb._base_acceleration(q, nu, W, b)
        r = tb._ring_residual(p, q, w, wdot, nu, nu_dot, W, pl)
    xdot = ca.vertcat(kin.pose_rate(q, w), wdot, nu_dot)
    return xdot, r, tb.interface_load_absolute(p, q, w, wdot, nu, nu_dot, pl)


_SIZES = {"fixed": (12, 6), "(a) full": (18, 12), "(a') full, nu_dot explicit": (18, 6), "(b) momentum": (15, 6)}


def element(p: Params, variant: str, cse: bool = False) -> dict[str, ca.Function]:
    """One Hermite-Simpson element of ``variant`` (module docstring): Functions E (z, frac,
    payload, base) -> c, JE -> dc/dz, HE (..., lam) -> triu Hessian of lam . c."""
    nx, na = _SIZES[variant]
    T, frac = ca.SX.sym("T"), ca.SX.sym("frac")
    X, A, U = ca.SX.sym("X", nx, 3), ca.SX.sym("A", na, 3), ca.SX.sym("U", 6, 2)
    pl, b = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("base", BASE_SIZE)
    z = ca.vertcat(T, ca.vec(X), ca.vec(A), ca.vec(U))
    h = T * frac
    U_at = [U[:, 0] + t * (U[:, 1] - U[:, 0]) for t in _TAUS]  # the torque, linear between the knots
    pts = [_point(p, variant, X[:, j], A[:, j], U_at[j], pl, b) for j in range(len(_TAUS))]
    F = [pt[0] for pt in pts]
    simpson = X[:, 2] - X[:, 0] - h / 6 * (F[0] + 4 * F[1] + F[2])
    hermite = X[:, 1] - 0.5 * (X[:, 0] + X[:, 2]) - h / 8 * (F[0] - F[2])
    c = ca.vertcat(simpson, hermite, *[pts[j][1] for j in (1, 2)], *[pts[j][2] for j in (1, 2)])
    if cse:
        c = ca.cse(c)
    lam = ca.SX.sym("lam", c.numel())
    ins, names = [z, frac, pl, b], ["z", "frac", "payload", "base"]
    return {"E": ca.Function("element", ins, [c], names, ["c"]),
            "JE": ca.Function("element_jac", ins, [ca.jacobian(c, z)], names, ["jac"]),
            "HE": ca.Function("element_hess", ins + [lam], [ca.triu(ca.hessian(ca.dot(lam, c), z)[0])],
                              names + ["lam"], ["hess"])}


def _inputs(p: Params, variant: str, n_lam: int) -> list[np.ndarray]:
    """Numeric inputs of one element (a plausible, moving state), columns repeated _MAPPED times."""
    nx, na = _SIZES[variant]
    rng = np.random.default_rng(1)
    q = p.q_home + np.array([0.05, 0.02, -0.03, 0.03, -0.02, 0.04])
    w = np.array([-0.08, 0.01, -0.01, 0.003, -0.002, 0.002])
    extra = {12: [], 18: [0.01, -0.005, 0.004, 0.002, -0.001, 0.003], 15: [200.0, -500.0, 300.0]}[nx]
    x = np.concatenate([q, w, extra])
    X = np.stack([x + 1e-3 * rng.standard_normal(nx) for _ in _TAUS], axis=1)
    A = 0.05 * rng.standard_normal((na, 3))
    U = rng.uniform(-1.0, 1.0, (6, 2))
    z = np.concatenate([[1.0], X.ravel(order="F"), A.ravel(order="F"), U.ravel(order="F")])
    pl = payload_vector(*_PAYLOAD)
    cols = [z, [0.05], pl, _BASE.vector(), rng.standard_normal(n_lam)]
    return [np.tile(np.asarray(col, float)[:, None], (1, _MAPPED)) for col in cols]


def _per_element(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, min) over ``repeats`` of one mapped call's time divided by the elements it evaluates [s]."""
    fn()  # warm-up
    per = [t / _MAPPED for t in timeit.Timer(fn).repeat(repeat=repeats, number=1)]
    return statistics.median(per), min(per)


def run(*, quick: bool = False) -> list[dict]:
    """Sizes and evaluation times of the variants' elements, with and without ca.cse (module docstring)."""
    t0 = time.perf_counter()
    p = default()
    repeats = _REPEATS[quick]
    tables = []
    for cse in (False, True):
        rows = []
        for variant in VARIANTS:
            fs = element(p, variant, cse)
            n_c = fs["E"].size1_out(0)
            args = _inputs(p, variant, n_c)
            times = {}
            for key, f in fs.items():
                mapped = f.map(_MAPPED)
                a = args if key == "HE" else args[:4]
                times[key] = _per_element(lambda m=mapped, a=a: m(*a), repeats)
            rows.append([variant, fs["E"].size1_in(0), n_c,
                         *[fs[k].n_instructions() for k in ("E", "JE", "HE")],
                         *[round(times[k][i] * 1e6, 2) for k in ("E", "JE", "HE") for i in (0, 1)]])
            log.debug("bench %s (cse %s): %s", variant, cse, rows[-1])
        tables.append({
            "title": f"models: floating-base transcription options, one Hermite-Simpson element"
                     f"{' (constraints through ca.cse)' if cse else ''}",
            "columns": ["variant", "element variables", "element constraints", "E instructions",
                        "JE instructions", "HE instructions", "E median [us]", "E min [us]", "JE median [us]",
                        "JE min [us]", "HE median [us]", "HE min [us]"],
            "rows": rows,
            "notes": "",
        })
    for t in tables:
        t["notes"] = (
            f"Times: SX virtual machine, per element, median and minimum over {repeats} repeats of a call mapped over "
            f"{_MAPPED} elements ({repeats * _MAPPED} evaluations per figure); one run "
            f"({'quick' if quick else 'full'}, {time.perf_counter() - t0:.1f} s) on {platform.machine()} with "
            f"{os.cpu_count()} CPUs, Python {platform.python_version()}, CasADi {ca.__version__}. Element: "
            f"Simpson and Hermite defects, the residual and the interface load at the midpoint and the end "
            f"(the other path limits are the same in every variant and left out). E constraints, JE their "
            f"Jacobian, HE the Hessian of lam . c (upper triangle).")
    return tables


# The capture of capture_study: an IDSS-corner start (0.1 m/s closing, 0.1 m lateral offset at
# 45 deg, 4 deg of tilt and roll), brought to relative rest in 5 s, torques within 4 N m and the
# interface load's components within 3000 N and 3000 N m (a stand-in for the planner's limits).
_CAPTURE_START = (np.array([0.0, 0.07, 0.07, 0.07, 0.05, 0.05]),          # pose offset from home
                  np.array([-0.1, -0.028, -0.028, 0.0035, 0.0025, 0.0025]))  # twist
_CAPTURE_HORIZON = 5.0  # s
_TORQUE_BOUND = 4.0  # N m
_LOAD_BOUND = 3000.0  # N, N m
# Row and variable scales: the planner's settings (planner/settings.toml [scaling]) and, for the
# base, its reaction speeds (a few cm/s, mrad/s) and a stack angular momentum of 1e4 N m s.
_X_SCALE = [0.1] * 9 + [0.01] * 3
_NU_SCALE = [0.01] * 3 + [0.001] * 3
_A_SCALE = [0.1] * 3 + [0.01] * 3
_SCALES = {"fixed": (_X_SCALE, _A_SCALE), "(a) full": (_X_SCALE + _NU_SCALE, _A_SCALE + _NU_SCALE),
           "(a') full, nu_dot explicit": (_X_SCALE + _NU_SCALE, _A_SCALE),
           "(b) momentum": (_X_SCALE + [1e4] * 3, _A_SCALE)}
_RESIDUAL_SCALE = 100.0  # N, N m
_IPOPT = {"tol": 1e-6, "acceptable_tol": 1e-5, "mu_strategy": "adaptive", "print_level": 0, "sb": "yes",
          "mumps_permuting_scaling": 0, "mumps_scaling": 0, "mumps_pivot_order": 0}  # the planner's


def _capture_nlp(p: Params, variant: str, intervals: int, cse: bool, x0: np.ndarray):
    """(solver, bounds) of the capture in ``variant``: a Hermite-Simpson NLP of mapped elements."""
    nx, na = _SIZES[variant]
    xsc, asc = (np.array(v, float) for v in _SCALES[variant])
    E = element(p, variant, cse)["E"]
    x, a, u = ca.SX.sym("x", nx), ca.SX.sym("a", na), ca.SX.sym("u", 6)
    pl_s, b_s = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("base", BASE_SIZE)
    _, r0, il0 = _point(p, variant, x, a, u, pl_s, b_s)
    start = ca.Function("start", [x, a, u, pl_s, b_s], [ca.vertcat(r0 / _RESIDUAL_SCALE, il0 / _LOAD_BOUND)])
    n_pts, N = 2 * intervals + 1, intervals
    Xs, As, U = ca.MX.sym("X", nx, n_pts), ca.MX.sym("A", na, n_pts), ca.MX.sym("U", 6, N + 1)
    X, A = ca.diag(ca.DM(xsc)) @ Xs, ca.diag(ca.DM(asc)) @ As
    Z = ca.vertcat(ca.DM.ones(1, N) * _CAPTURE_HORIZON,
                   ca.horzcat(*[ca.vec(X[:, 2 * k:2 * k + 3]) for k in range(N)]),
                   ca.horzcat(*[ca.vec(A[:, 2 * k:2 * k + 3]) for k in range(N)]),
                   ca.horzcat(*[ca.vec(U[:, k:k + 2]) for k in range(N)]))
    pl, b = payload_vector(*_PAYLOAD), _BASE.vector()
    C = E.map(N)(Z, 1.0 / N, ca.repmat(ca.DM(pl), 1, N), ca.repmat(ca.DM(b), 1, N))
    n_c = C.size1()
    n_r = (n_c - 2 * nx - 12) // 2
    row_scale = np.concatenate([1 / xsc, 1 / xsc, np.full(2 * n_r, 1 / _RESIDUAL_SCALE), np.full(12, 1 / _LOAD_BOUND)])
    g = ca.vertcat(ca.vec(ca.diag(ca.DM(row_scale)) @ C), start(X[:, 0], A[:, 0], U[:, 0], pl, b))
    ua, ub = U[:, :-1], U[:, 1:]
    f = _CAPTURE_HORIZON / N / 3 * ca.sum1(ca.sum2(ua * ua + ua * ub + ub * ub))
    V = ca.vertcat(ca.vec(Xs), ca.vec(As), ca.vec(U))
    lbx, ubx = np.full(V.numel(), -np.inf), np.full(V.numel(), np.inf)
    ix = lambda k: nx * k + np.arange(nx)  # noqa: E731 - the state at point k
    ia = lambda k: nx * n_pts + na * k + np.arange(na)  # noqa: E731 - the algebraic variables at k
    iu = nx * n_pts + na * n_pts + np.arange(6 * (N + 1))
    lbx[ix(0)] = ubx[ix(0)] = x0 / xsc
    lbx[ix(n_pts - 1)[6:12]] = ubx[ix(n_pts - 1)[6:12]] = 0.0  # relative rest at the end
    lbx[ia(n_pts - 1)[:6]] = ubx[ia(n_pts - 1)[:6]] = 0.0
    lbx[iu], ubx[iu] = -_TORQUE_BOUND, _TORQUE_BOUND
    lbg, ubg = np.zeros(g.numel()), np.zeros(g.numel())
    loads = np.concatenate([n_c * k + np.arange(n_c - 12, n_c) for k in range(N)] + [np.arange(n_c * N + n_r, g.numel())])
    lbg[loads], ubg[loads] = -1.0, 1.0
    guess = np.zeros(V.numel())
    for k in range(n_pts):
        guess[ix(k)] = x0 / xsc
    solver = ca.nlpsol("capture", "ipopt", {"x": V, "f": f, "g": g}, {"ipopt": _IPOPT, "print_time": False})
    return solver, {"x0": guess, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}


def capture_study(*, intervals: int = 40, cse: bool = True, repeats: int = 3) -> dict:
    """One capture (module docstring) solved in every variant; a table of the NLP's size, Ipopt's
    iterations and objective, and the median solve time over ``repeats`` split into evaluations
    and Ipopt's own work. The base starts at rest; (b) takes P = 0 (the stack's centre-of-mass
    frame: the relative motion is the same) and the start's angular momentum."""
    t0 = time.perf_counter()
    p = default()
    pl, b = payload_vector(*_PAYLOAD), _BASE.vector()
    q0, w0 = p.q_home + _CAPTURE_START[0], _CAPTURE_START[1]
    H0 = np.array(tb.stack_momentum(p, ca.DM(q0), ca.DM(w0), ca.DM.zeros(6), ca.DM(pl), ca.DM(b))).ravel()[3:]
    starts = {"fixed": [], "(a) full": [0.0] * 6, "(a') full, nu_dot explicit": [0.0] * 6, "(b) momentum": H0}
    rows = []
    for variant in VARIANTS:
        solver, args = _capture_nlp(p, variant, intervals, cse, np.concatenate([q0, w0, starts[variant]]))
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            sol = solver(**args)
            times.append(time.perf_counter() - t)
        st = solver.stats()
        evals = sum(v for k, v in st.items() if k.startswith("t_wall_nlp_"))
        own = (times[-1] - evals) / max(st["iter_count"], 1)
        rows.append([variant, int(args["x0"].size), int(args["lbg"].size), st["return_status"], st["iter_count"],
                     round(float(sol["f"]), 6), round(statistics.median(times) * 1e3, 1), round(evals * 1e3, 1),
                     round(own * 1e3, 2)])
    return {
        "title": f"models: one capture, {intervals} Hermite-Simpson intervals, in every variant"
                 f"{' (constraints through ca.cse)' if cse else ''}",
        "columns": ["variant", "NLP variables", "NLP constraints", "Ipopt status", "iterations", "objective [N^2 m^2 s]",
                    "solve median [ms]", "evaluations [ms]", "Ipopt's own per iteration [ms]"],
        "rows": rows,
        "notes": (f"{repeats} solves per variant from the same guess, one run ({time.perf_counter() - t0:.1f} s) on "
                  f"{platform.machine()} with {os.cpu_count()} CPUs, CasADi {ca.__version__}; derivatives by CasADi "
                  f"through the mapped SX elements, nothing compiled (the planner compiles its element blocks, "
                  f"so there Ipopt's own work weighs more). 12 t payload 3 m ahead, 26 t base 4 m behind; the "
                  f"floating-base objectives are equal (the same plan in three forms) and below the fixed "
                  f"base's (the base gives way). Evaluations and Ipopt's own work from the last solve."),
    }


if __name__ == "__main__":  # pragma: no cover - manual use
    import json

    print(json.dumps([*run(quick=True), capture_study()], indent=2))
