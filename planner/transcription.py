"""Direct collocation of the docking problems: the NLP of one problem shape, built once.

State x = (q, w): the pose and the twist (v, omega) in B, so that every kinematic quantity is
closed form (inverse kinematics, the leg matrix A, alpha_dot = A w / lambda); the dynamics enter
as the Newton-Euler residual of :func:`models.dynamics.dynamics_residual`, an implicit
(inverse-dynamics) form with the twist rate a = dw/dt as an algebraic variable at every
collocation point: no matrix is inverted inside the NLP and no forward kinematics appears.

The shape (parameters, phases, method, degree, intervals) fixes the NLP; everything that varies
per request is an NLP parameter or a bound: the payload, the mesh (interval fractions), the
objective weights (parameters); the start state, the goal, the horizons and every limit
(bounds). Decision variables and constraints are scaled to order one (planner/settings.toml).

Layout of the samples ("points") of a plan, phases chained with shared boundary points:
  hermite-simpson: knot, midpoint, knot, ..., knot (2 N + 1 points);
  legendre-gauss-radau: start, then the d Radau points of each interval (N d + 1 points).
  In both the torque is linear on each interval (decision values at the knots), so linear
  interpolation between samples is exactly the control the NLP used. (Torques free at every
  Radau point would make the control kink inside intervals, where the Radau quadrature is
  not exact: the optimizer then exploits that error with torques that ring between points.)
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Any

import casadi as ca
import numpy as np

from models import PAYLOAD_SIZE, Params
from models import dynamics as dyn
from models import kinematics as kin

from .problem import Problem, Transcription, settings

__all__ = ["Shape", "CollocationNLP", "PATH_GROUPS", "path_layout", "compiled"]

log = logging.getLogger(__name__)

# Path constraint groups at every point, in order, with their sizes.
PATH_GROUPS = (("stroke", 6), ("speed", 6), ("cone_base", 6), ("cone_ring", 6), ("singularity", 1),
               ("axial", 1), ("lateral", 1), ("bending", 1), ("torsion", 1))
N_PATH = sum(n for _, n in PATH_GROUPS)


def path_layout() -> dict[str, slice]:
    """Slices of the path vector per group."""
    out, i = {}, 0
    for name, n in PATH_GROUPS:
        out[name] = slice(i, i + n)
        i += n
    return out


@dataclasses.dataclass(frozen=True)
class Shape:
    """What fixes the NLP: parameter digest, phase count, method, degree, intervals per phase."""

    digest: str
    n_phases: int
    method: str
    degree: int
    intervals: tuple[int, ...]

    @classmethod
    def of(cls, problem: Problem, tr: Transcription) -> "Shape":
        ints = tr.per_phase(len(problem.phases))
        deg = tr.degree if tr.method == "legendre-gauss-radau" else 3
        return cls(problem.params.digest(), len(problem.phases), tr.method, deg, ints)


def _scales() -> dict[str, float]:
    return settings()["scaling"]


def point_function(p: Params) -> tuple[ca.Function, ca.Function]:
    """(x, a, tau, payload) -> (xdot, scaled residual (6,)) and (x, a, payload) -> path (N_PATH,), SX."""
    s = _scales()
    x, a, tau = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    pl = ca.SX.sym("payload", PAYLOAD_SIZE)
    q, w = x[0:6], x[6:12]
    xdot = ca.vertcat(kin.pose_rate(q, w), a)
    r = dyn.dynamics_residual(p, q, w, a, tau, ca.DM.zeros(6), pl)
    r = ca.vertcat(r[0:3] / s["force"], r[3:6] / s["moment"])
    L = kin.leg_lengths(p, q)
    ad = kin.input_rates(p, q, w) / p.alpha_dot_max
    cb, cr = kin.cone_cosines(p, q)
    det = dyn.singularity_measure(p, q)
    il = dyn.interface_load(p, q, w, a, pl)
    F, M = il[0:3], il[3:6]
    path = ca.vertcat(L, ad, cb, cr, det, F[0] / p.axial_max, (F[1] ** 2 + F[2] ** 2) / p.lateral_max ** 2,
                      (M[1] ** 2 + M[2] ** 2) / p.bending_max ** 2, M[0] / p.torsion_max)
    return (ca.Function("point", [x, a, tau, pl], [xdot, r], ["x", "a", "tau", "payload"], ["xdot", "residual"]),
            ca.Function("path", [x, a, pl], [path], ["x", "a", "payload"], ["path"]))


def path_bounds(p: Params, enabled: frozenset[str], n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the scaled path constraints at every point, tightened by the margin, (N_PATH n,)."""
    m = settings()["margins"]["limit"]
    inf = math.inf
    lb, ub = np.full(N_PATH, -inf), np.full(N_PATH, inf)
    lay = path_layout()
    if "stroke" in enabled:
        span = p.L_max - p.L_min
        lb[lay["stroke"]], ub[lay["stroke"]] = p.L_min + m * span, p.L_max - m * span
    if "speed" in enabled:
        lb[lay["speed"]], ub[lay["speed"]] = -(1 - m), 1 - m
    if "cone" in enabled:
        c = math.cos(p.cone * (1 - m))
        lb[lay["cone_base"]] = c
        lb[lay["cone_ring"]] = c
    if "singularity" in enabled:
        lb[lay["singularity"]] = p.singularity_margin * (1 + m)
    if "interface" in enabled:
        lb[lay["axial"]], ub[lay["axial"]] = -(1 - m), 1 - m
        ub[lay["lateral"]] = (1 - m) ** 2
        ub[lay["bending"]] = (1 - m) ** 2
        lb[lay["torsion"]], ub[lay["torsion"]] = -(1 - m), 1 - m
    return np.tile(lb, n_points), np.tile(ub, n_points)


class _Deadline(ca.Callback):
    """Ipopt iteration callback that stops the solve past a wall-clock deadline."""

    def __init__(self):
        ca.Callback.__init__(self)
        self.deadline = math.inf
        self.construct("deadline", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        # Only the objective is taken: passing the iterate's vectors to Python costs
        # milliseconds per iteration.
        return ca.Sparsity.dense(1) if ca.nlpsol_out(i) == "f" else ca.Sparsity(0, 0)

    def eval(self, arg):
        return [1 if time.monotonic() > self.deadline else 0]


class CollocationNLP:
    """The NLP of one :class:`Shape`, with its Ipopt solver, built once and solved many times."""

    def __init__(self, params: Params, shape: Shape):
        t0 = time.perf_counter()
        self.params, self.shape = params, shape
        s = _scales()
        P = shape.n_phases
        self.n_int = sum(shape.intervals)
        self.phase_of_interval = np.repeat(np.arange(P), shape.intervals)
        hs = shape.method == "hermite-simpson"
        d = 2 if hs else shape.degree  # points per interval after its start
        self.points_per_interval = d
        self.n_points = self.n_int * d + 1
        Np, Ni = self.n_points, self.n_int

        # Scales of x = (q, w), a and tau.
        xs = np.array([s["position"]] * 3 + [s["angle"]] * 3 + [s["velocity"]] * 3 + [s["angular_velocity"]] * 3)
        as_ = np.array([s["acceleration"]] * 3 + [s["angular_acceleration"]] * 3)
        us = np.full(6, s["torque"])
        self.x_scale, self.a_scale, self.u_scale, self.T_scale = xs, as_, us, s["horizon"]

        # Controls: torques at the knots, linear on each interval.
        knot_idx = np.arange(0, Np, d)
        self.u_points = knot_idx
        Nu = len(self.u_points)

        self._off = {"T": 0, "X": P, "A": P + 12 * Np, "U": P + 12 * Np + 6 * Np}
        self.nv = P + 18 * Np + 6 * Nu
        self.np_ = PAYLOAD_SIZE + Ni + 2
        if hs:
            tc = np.array([0.0, 0.5, 1.0])
        else:
            tc = np.array([0.0] + ca.collocation_points(d, "radau"))
        self.taus = tc
        # Path constraints at the nodes: HS knots (midpoints are checked by the verification),
        # every LGR collocation point.
        mid_path = hs and settings()["nlp"]["path_at_midpoints"]
        own_path = [1, 2] if mid_path else ([2] if hs else list(range(1, d + 1)))
        self.path_points = np.array([0] + [i * d + j for i in range(Ni) for j in own_path])

        E, JE, HE, E0, JE0, HE0, GE = self._element_functions(params, hs, d, own_path)
        self.n_c, self.n_c0 = E.size1_out(0), E0.size1_out(0)
        # Global indices of each element's variables (element-local order is increasing).
        off = self._off
        idx = np.empty((E.size1_in(0), Ni), dtype=int)
        for i in range(Ni):
            pts = np.arange(i * d, i * d + d + 1)
            ctrl = np.array([i, i + 1])
            idx[:, i] = np.concatenate([[self.phase_of_interval[i]],
                                        (off["X"] + 12 * pts[:, None] + np.arange(12)).ravel(),
                                        (off["A"] + 6 * pts[:, None] + np.arange(6)).ravel(),
                                        (off["U"] + 6 * ctrl[:, None] + np.arange(6)).ravel()])
        idx0 = np.concatenate([off["X"] + np.arange(12), off["A"] + np.arange(6), off["U"] + np.arange(6)])
        assert all(np.all(np.diff(idx[:, i]) > 0) for i in range(Ni))

        V = ca.MX.sym("V", self.nv)
        Pv = ca.MX.sym("p", self.np_)
        pl, frac, wts = Pv[0:PAYLOAD_SIZE], Pv[PAYLOAD_SIZE:PAYLOAD_SIZE + Ni], Pv[PAYLOAD_SIZE + Ni:]
        nz = idx.shape[0]
        Z = ca.reshape(V[idx.ravel(order="F").tolist()], nz, Ni)
        z0 = V[idx0.tolist()]
        PL = ca.repmat(pl, 1, Ni)
        W = ca.repmat(wts, 1, Ni)
        Em = E.map(Ni, settings()["nlp"]["map"])
        C, Fo, Jt = Em(Z, frac.T, PL, W)
        c0 = E0(z0, pl)
        Ttot = ca.sum1(V[0:P]) * self.T_scale
        g = ca.vertcat(c0, ca.vec(C), Ttot)
        f = ca.sum2(Fo) + wts[1] * ca.sum1(V[0:P])
        self.ng = g.numel()
        self._torque_integral = ca.Function("torque_integral", [V, Pv], [ca.sum2(Jt)])
        self._g_layout(E, own_path, hs, d)

        # Jacobian of g: element blocks placed by their rows and columns (no overlaps).
        sJ, sJ0 = JE.sparsity_out(0), JE0.sparsity_out(0)
        rJ, cJ = (np.array(v) for v in sJ.get_triplet())
        rJ0, cJ0 = (np.array(v) for v in sJ0.get_triplet())
        rows = [rJ0, *[self.n_c0 + i * self.n_c + rJ for i in range(Ni)], np.full(P, self.ng - 1)]
        cols = [idx0[cJ0], *[idx[cJ, i] for i in range(Ni)], np.arange(P)]
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        spJ, mapJ = ca.Sparsity.triplet(self.ng, self.nv, rows.tolist(), cols.tolist(), True)
        JEm = JE.map(Ni, settings()["nlp"]["map"])(Z, frac.T, PL, W)
        vals = ca.vertcat(JE0(z0, pl).nz[:], JEm.nz[:], ca.DM.ones(P) * self.T_scale)
        inv = np.empty(len(mapJ), dtype=int)
        inv[np.array(mapJ)] = np.arange(len(mapJ))
        jac = ca.MX(spJ, vals[inv.tolist()])
        jac_g = ca.Function("nlp_jac_g", [V, Pv], [g, jac], ["x", "p"], ["g", "jac_g_x"])

        # Hessian of the Lagrangian (upper triangle): element blocks summed where they share variables.
        sH, sH0 = HE.sparsity_out(0), HE0.sparsity_out(0)
        rH, cH = (np.array(v) for v in sH.get_triplet())
        rH0, cH0 = (np.array(v) for v in sH0.get_triplet())
        rows = np.concatenate([idx0[rH0], *[idx[rH, i] for i in range(Ni)]])
        cols = np.concatenate([idx0[cH0], *[idx[cH, i] for i in range(Ni)]])
        spH, mapH = ca.Sparsity.triplet(self.nv, self.nv, rows.tolist(), cols.tolist(), True)
        S = ca.DM.triplet(np.array(mapH).tolist(), list(range(len(mapH))), ca.DM.ones(len(mapH)),
                          spH.nnz(), len(mapH))
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.ng)
        lam0 = lam_g[0:self.n_c0]
        lamC = ca.reshape(lam_g[self.n_c0:self.n_c0 + self.n_c * Ni], self.n_c, Ni)
        HEm = HE.map(Ni, settings()["nlp"]["map"])(Z, frac.T, PL, W, lamC, ca.repmat(lam_f, 1, Ni))
        hvals = ca.mtimes(S, ca.vertcat(HE0(z0, pl, lam0).nz[:], HEm.nz[:]))
        hess = ca.MX(spH, hvals)
        hess_lag = ca.Function("nlp_hess_l", [V, Pv, lam_f, lam_g], [hess],
                               ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

        # Gradient of the objective: element gradients summed, plus the linear time term.
        sG = GE.sparsity_out(0)
        rG = np.array(sG.get_triplet()[0])
        grows = np.concatenate([idx[rG, i] for i in range(Ni)])
        SG = ca.DM.triplet(grows.tolist(), list(range(len(grows))), ca.DM.ones(len(grows)), self.nv, len(grows))
        GEm = GE.map(Ni, settings()["nlp"]["map"])(Z, frac.T, PL, W)
        tvec = ca.vertcat(ca.repmat(wts[1], P, 1), ca.MX.zeros(self.nv - P, 1))
        grad = ca.mtimes(SG, GEm.nz[:]) + tvec
        grad_f = ca.Function("nlp_grad_f", [V, Pv], [f, grad], ["x", "p"], ["f", "grad_f_x"])

        opts_ipopt = {k: v for k, v in settings()["ipopt"].items()}
        opts_ipopt["print_level"] = int(opts_ipopt["print_level"])
        self._cb = _Deadline()
        opts = {"ipopt": opts_ipopt, "print_time": False, "hess_lag": hess_lag, "jac_g": jac_g, "grad_f": grad_f,
                "iteration_callback": self._cb, "iteration_callback_ignore_errors": False}
        self.derivatives = {"f_g": ca.Function("nlp_f_g", [V, Pv], [f, g], ["x", "p"], ["f", "g"]),
                            "grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}
        self.solver = ca.nlpsol("collocation", "ipopt", {"x": V, "p": Pv, "f": f, "g": g}, opts)
        self.build_time = time.perf_counter() - t0
        log.info("built %s: %d variables, %d constraints in %.3f s", shape, self.nv, self.ng, self.build_time)

    # -- elements -----------------------------------------------------------------------
    def _element_functions(self, p: Params, hs: bool, d: int, own_path: list[int]):
        """SX functions of one interval (element) and of the start point, with their exact
        Jacobians and Hessians: the NLP's derivatives are these blocks, placed and summed.

        Element variables z (scaled): T of its phase, x and a at its d + 1 points, torques at
        its controls (HS: the two knots; LGR: every point). Outputs: constraints c =
        (collocation defects, dynamics residuals at points 1..d, path at ``own_path``), the
        objective term and the torque integral.
        """
        sc = _scales()
        n_ctrl = 2
        zT = ca.SX.sym("T")
        zX, zA, zU = ca.SX.sym("X", 12, d + 1), ca.SX.sym("A", 6, d + 1), ca.SX.sym("U", 6, n_ctrl)
        z = ca.vertcat(zT, ca.vec(zX), ca.vec(zA), ca.vec(zU))
        frac, pl, wts = ca.SX.sym("frac"), ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("weights", 2)
        X = ca.diag(ca.DM(self.x_scale)) @ zX
        A = ca.diag(ca.DM(self.a_scale)) @ zA
        Uc = ca.diag(ca.DM(self.u_scale)) @ zU
        # The torque is linear on each interval (its knot values): the linear interpolation the
        # reply declares between samples is then exactly the control the NLP used.
        U = ca.horzcat(*[Uc[:, 0] + float(tj) * (Uc[:, 1] - Uc[:, 0]) for tj in self.taus])
        h = zT * self.T_scale * frac
        pt, pth = point_function(p)
        F = ca.horzcat(*[pt(X[:, j], A[:, j], U[:, j], pl)[0] for j in range(d + 1)])
        xsd = ca.diag(ca.DM(1.0 / self.x_scale))
        if hs:
            simpson = X[:, 2] - X[:, 0] - h / 6 * (F[:, 0] + 4 * F[:, 1] + F[:, 2])
            hermite = X[:, 1] - 0.5 * (X[:, 0] + X[:, 2]) - h / 8 * (F[:, 0] - F[:, 2])
            defects = ca.vertcat(xsd @ simpson, xsd @ hermite)
        else:
            D = _lagrange_derivative(self.taus)
            defects = ca.vec(xsd @ (X @ ca.DM(D[1:, :].T) - h * F[:, 1:]))
        resid = [pt(X[:, j], A[:, j], U[:, j], pl)[1] for j in range(1, d + 1)]
        path = [pth(X[:, j], A[:, j], pl) for j in own_path]
        c = ca.vertcat(defects, *resid, *path)
        seg = ca.DM(np.diff(self.taus))
        ua, ub = U[:, :-1], U[:, 1:]
        Jt = h / 3 * ca.dot(seg, ca.sum1(ua * ua + ua * ub + ub * ub).T)
        fo = wts[0] * Jt / sc["objective"]
        self._n_def = defects.numel()
        lam, sig = ca.SX.sym("lam", c.numel()), ca.SX.sym("sigma")
        ins, names = [z, frac, pl, wts], ["z", "frac", "payload", "weights"]
        E = ca.Function("element", ins, [c, fo, Jt], names, ["c", "f", "J"])
        GE = ca.Function("element_grad", ins, [ca.gradient(fo, z)], names, ["grad"])
        JE = ca.Function("element_jac", ins, [ca.jacobian(c, z)], names, ["jac"])
        H = ca.triu(ca.hessian(sig * fo + ca.dot(lam, c), z)[0])
        HE = ca.Function("element_hess", ins + [lam, sig], [H], names + ["lam", "sigma"], ["hess"])
        # The start point: dynamics residual and path constraints at t = 0.
        x0, a0, u0 = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("u", 6)
        z0 = ca.vertcat(x0, a0, u0)
        X0 = ca.DM(self.x_scale) * x0
        A0 = ca.DM(self.a_scale) * a0
        U0 = ca.DM(self.u_scale) * u0
        c0 = ca.vertcat(pt(X0, A0, U0, pl)[1], pth(X0, A0, pl))
        lam0 = ca.SX.sym("lam", c0.numel())
        E0 = ca.Function("start", [z0, pl], [c0], ["z", "payload"], ["c"])
        JE0 = ca.Function("start_jac", [z0, pl], [ca.jacobian(c0, z0)], ["z", "payload"], ["jac"])
        HE0 = ca.Function("start_hess", [z0, pl, lam0], [ca.triu(ca.hessian(ca.dot(lam0, c0), z0)[0])],
                          ["z", "payload", "lam"], ["hess"])
        if jit_enabled():
            # Compile the heavy derivative blocks; E and E0 stay SX (cheap, and casadi takes
            # the objective's gradient through them).
            JE, HE, JE0, HE0, GE = (compiled(f) for f in (JE, HE, JE0, HE0, GE))
        return E, JE, HE, E0, JE0, HE0, GE

    def _g_layout(self, E: ca.Function, own_path: list[int], hs: bool, d: int) -> None:
        """Index arrays into g: path constraints per path point, and the dynamics rows."""
        Ni = self.n_int
        rows = [6 + np.arange(N_PATH)]
        dyn = [np.arange(6)]
        for i in range(Ni):
            base = self.n_c0 + i * self.n_c
            dyn.append(base + np.arange(self._n_def + 6 * d))
            for k in range(len(own_path)):
                rows.append(base + self._n_def + 6 * d + N_PATH * k + np.arange(N_PATH))
        self.g_path_index = np.stack(rows)  # (len(path_points), N_PATH)
        self.g_dynamics_index = np.concatenate(dyn)

    # -- packing ------------------------------------------------------------------------
    def pack(self, T, X, A, U) -> np.ndarray:
        """Scaled decision vector from physical T (P,), X (Np, 12), A (Np, 6), U (Nu, 6)."""
        return np.concatenate([np.asarray(T) / self.T_scale,
                               (np.asarray(X) / self.x_scale).ravel(),
                               (np.asarray(A) / self.a_scale).ravel(),
                               (np.asarray(U) / self.u_scale).ravel()])

    def unpack(self, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Physical (T (P,), X (Np, 12), A (Np, 6), U at all points (Np, 6)) from the vector."""
        v = np.asarray(v, float).ravel()
        P, Np = self.shape.n_phases, self.n_points
        o = self._off
        T = v[:P] * self.T_scale
        X = v[o["X"]:o["A"]].reshape(Np, 12) * self.x_scale
        A = v[o["A"]:o["U"]].reshape(Np, 6) * self.a_scale
        Uk = v[o["U"]:].reshape(-1, 6) * self.u_scale
        d = self.points_per_interval
        U = np.empty((Np, 6))
        U[0::d] = Uk
        for j in range(1, d):
            U[j::d] = Uk[:-1] + self.taus[j] * (Uk[1:] - Uk[:-1])
        return T, X, A, U

    def knot_controls(self, U_points: np.ndarray) -> np.ndarray:
        """The control decision values (Nu, 6) from torques at all points."""
        return np.asarray(U_points)[self.u_points]

    def phase_end_points(self) -> np.ndarray:
        """Point index of the end of each phase, (P,)."""
        return np.cumsum(self.shape.intervals) * self.points_per_interval

    def times(self, T: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """Sample times (Np,) [s] for phase horizons T and mesh fractions."""
        h = T[self.phase_of_interval] * frac
        t0 = np.concatenate([[0.0], np.cumsum(h)])
        t = np.empty(self.n_points)
        d = self.points_per_interval
        for i in range(self.n_int):
            t[i * d:i * d + d + 1] = t0[i] + h[i] * self.taus
        return t

    def point_phase(self) -> np.ndarray:
        """Phase index of each point (a boundary point belongs to the phase it ends), (Np,)."""
        d = self.points_per_interval
        ph = np.empty(self.n_points, dtype=int)
        ph[0] = 0
        for i in range(self.n_int):
            ph[i * d + 1:i * d + d + 1] = self.phase_of_interval[i]
        return ph

    def torque_integral(self, v, pvec) -> float:
        """Integral of tau^T tau of the decision vector [N^2 m^2 s]."""
        return float(self._torque_integral(v, pvec))

    # -- bounds -------------------------------------------------------------------------
    def bounds(self, problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbx, ubx, lbg, ubg) for a problem of this shape."""
        p = problem.params
        inf = math.inf
        Np = self.n_points
        o = self._off
        lbx, ubx = np.full(self.nv, -inf), np.full(self.nv, inf)
        for k, ph in enumerate(problem.phases):
            lbx[k], ubx[k] = ph.duration_min / self.T_scale, ph.duration_max / self.T_scale
        Xl = np.full((Np, 12), -inf)
        Xu = np.full((Np, 12), inf)
        Xl[0] = Xu[0] = problem.x0
        for k, e in enumerate(self.phase_end_points()):
            Xl[e, :6], Xu[e, :6] = problem.phases[k].end_lb, problem.phases[k].end_ub
            Xl[e, 6:], Xu[e, 6:] = 0.0, 0.0
        # Keep the Euler angles inside the chart (pitch away from +-pi/2).
        pb = settings()["nlp"]["pitch_bound"]
        Xl[:, 4] = np.maximum(Xl[:, 4], -pb)
        Xu[:, 4] = np.minimum(Xu[:, 4], pb)
        lbx[o["X"]:o["A"]] = (Xl / self.x_scale).ravel()
        ubx[o["X"]:o["A"]] = (Xu / self.x_scale).ravel()
        if "torque" in problem.constraints:
            m = settings()["margins"]["limit"]
            tmax = p.tau_max * (1 - m) / self.u_scale[0]
            lbx[o["U"]:] = -tmax
            ubx[o["U"]:] = tmax
        lbg, ubg = np.zeros(self.ng), np.zeros(self.ng)
        pl, pu = path_bounds(p, problem.constraints, len(self.path_points))
        lbg[self.g_path_index.ravel()], ubg[self.g_path_index.ravel()] = pl, pu
        if problem.total_duration is None:
            lbg[-1], ubg[-1] = -inf, inf
        else:
            lbg[-1], ubg[-1] = problem.total_duration
        return lbx, ubx, lbg, ubg

    def parameters(self, problem: Problem, frac: np.ndarray) -> np.ndarray:
        """The NLP parameter vector: payload, mesh fractions, objective weights (scaled)."""
        return np.concatenate([problem.payload, frac, [problem.weight_torque, problem.weight_time]])

    def path_values(self, sol_g: np.ndarray) -> np.ndarray:
        """The scaled path constraint values at the path points, (len(path_points), N_PATH)."""
        return np.asarray(sol_g).ravel()[self.g_path_index]

    # -- solve --------------------------------------------------------------------------
    def solve(self, problem: Problem, frac: np.ndarray, guess: np.ndarray, *, deadline: float = math.inf,
              lam_x=None, lam_g=None) -> dict[str, Any]:
        """Run Ipopt from ``guess`` (scaled vector); returns the raw solution and statistics."""
        lbx, ubx, lbg, ubg = self.bounds(problem)
        pvec = self.parameters(problem, frac)
        x0 = np.clip(guess, lbx, ubx)
        self._cb.deadline = deadline
        args = dict(x0=x0, p=pvec, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if lam_x is not None and lam_g is not None:
            args.update(lam_x0=lam_x, lam_g0=lam_g)
        t0 = time.perf_counter()
        sol = self.solver(**args)
        dt = time.perf_counter() - t0
        st = self.solver.stats()
        return {"x": np.array(sol["x"]).ravel(), "g": np.array(sol["g"]).ravel(), "f": float(sol["f"]),
                "lam_x": np.array(sol["lam_x"]).ravel(), "lam_g": np.array(sol["lam_g"]).ravel(),
                "status": st.get("return_status", "unknown"), "success": bool(st.get("success", False)),
                "iterations": int(st.get("iter_count", 0)), "solve_time": dt, "p": pvec,
                "lbg": lbg, "ubg": ubg, "lbx": lbx, "ubx": ubx}


def _lagrange_derivative(tc: np.ndarray) -> np.ndarray:
    """D[j, r] = derivative of the r-th Lagrange basis polynomial on nodes tc, at tc[j]."""
    n = len(tc)
    D = np.zeros((n, n))
    for r in range(n):
        coef = np.poly1d([1.0])
        for m in range(n):
            if m != r:
                coef *= np.poly1d([1.0, -tc[m]]) / (tc[r] - tc[m])
        D[:, r] = np.polyder(coef)(tc)
    return D


def jit_enabled() -> bool:
    """Whether element derivatives are compiled: settings nlp.jit, or DOCKPLAN_JIT=1|0."""
    import os

    env = os.environ.get("DOCKPLAN_JIT")
    return settings()["nlp"]["jit"] if env is None else env.strip() not in ("", "0", "false", "no")


def compiled(f: ca.Function) -> ca.Function:
    """``f`` compiled to C (gcc, ``nlp.jit_flags``) and loaded, with the shared object cached
    under ``nlp.cache_dir`` by a hash of the function. The element functions do not depend on
    the mesh: one compilation per machine, parameter set and method serves every shape."""
    import hashlib
    import os
    import subprocess
    from pathlib import Path

    cfg = settings()["nlp"]
    cache = Path(os.path.expanduser(os.environ.get("DOCKPLAN_CACHE", cfg["cache_dir"])))
    cache.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha256((f.serialize() + " ".join(cfg["jit_flags"])).encode()).hexdigest()[:20]
    name = f"{f.name()}_{key}"
    so = cache / f"{name}.so"
    if not so.exists():
        cwd = os.getcwd()
        try:
            os.chdir(cache)
            f.generate(f"{name}.c", {"with_header": False})
        finally:
            os.chdir(cwd)
        tmp = cache / f"{name}.{os.getpid()}.so"
        subprocess.run(["gcc", *cfg["jit_flags"], "-fPIC", "-shared", str(cache / f"{name}.c"), "-o", str(tmp)],
                       check=True, capture_output=True)
        os.replace(tmp, so)
    return ca.external(f.name(), str(so))
