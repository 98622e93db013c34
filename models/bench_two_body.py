"""Benchmark of the floating base's transcription options (bench contract: ``run(*, quick=False)
-> list[dict]``, tables with ``title``, ``columns``, ``rows``, ``notes``).

One Hermite-Simpson element as planner/transcription.py builds it (the state at the interval's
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

__all__ = ["run", "element", "VARIANTS"]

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


if __name__ == "__main__":  # pragma: no cover - manual use
    import json

    print(json.dumps(run(quick=True), indent=2))
