"""Direct collocation of the docking problems: the NLP of one problem shape, built once.

State x = (q, w): the pose and the twist (v, omega) in B, so that every kinematic quantity is
closed form (inverse kinematics, the leg matrix A, alpha_dot = A w / lambda); the dynamics enter
as the Newton-Euler residual of :func:`models.dynamics.dynamics_residual`, an implicit
(inverse-dynamics) form with the twist rate a = dw/dt as an algebraic variable at every
collocation point: no matrix is inverted inside the NLP and no forward kinematics appears.

The shape (parameters, phases, method, degree, intervals) fixes the NLP; everything that varies
per request is an NLP parameter or a bound: the payload, the mesh (interval fractions), the
objective weights (parameters); the start state, the goal, the horizons and every limit
(bounds). Decision variables and constraints are scaled to order one (settings ``scaling``).

The house: :mod:`planner.layout` places variables and constraints (stage by stage),
:mod:`planner.limits` says what the limits are, this module builds the element functions (one
interval's constraints and objective with their exact Jacobian and Hessian, optionally compiled)
and assembles the NLP's derivatives from them, and :mod:`planner.backends` solves it. In both
transcriptions the torque is linear on each interval (decision values at the knots), so linear
interpolation between samples is exactly the control the NLP used. (Torques free at every Radau
point would make the control kink inside intervals, where the Radau quadrature is not exact: the
optimizer then exploits that error with torques that ring between points.)

Failed drives (a problem's ``faults``, models/MODEL.md "Failed drives"). What enters the
dynamics at a point is :func:`drive_torque` of the knot torques and the point's state: the
commanded torque (the knot values, linear on the interval: zero, by bounds, for a drive that
gives no command), minus each shorted drive's back-EMF damping times its input rate at that
point, plus each locked drive's brake reaction. weak, free and shorted keep the NLP of the
healthy shape: their per-drive bounds (a weak drive's scaled limits, the knot torques of the
others fixed at zero) and the damping (an NLP parameter, zero for a healthy drive) change, not
its size. A shape with k locked legs (:attr:`Shape.locked`) adds k rows at every collocation
point after the start, the locked legs' input rates held at zero (the velocity-level constraint
A_i w = 0; the start's is zero, or the request is refused), and the reactions as k decision
values at every point (models/MODEL.md "Failed drives" has why not the knot torques, linear on
each interval); which legs they are is an NLP parameter (a k x 6 selection), so one built NLP
serves every choice of k locked legs.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time

import casadi as ca
import numpy as np

from models import PAYLOAD_SIZE, Params
from models import dynamics as dyn
from models import kinematics as kin

from . import limits as lim_
from .backends import BackendResult, backend
from .config import Settings
from .layout import Layout, Scales
from .jit import compiled, compiled_path, jit_mode
from .limits import N_PATH
from .problem import Problem, Transcription, input_rates

__all__ = ["Shape", "CollocationNLP", "point_function", "drive_torque", "recovery_ramp", "relaxed"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Shape:
    """What fixes the NLP: parameter digest, phase count, method, degree, intervals per phase,
    the number of locked drives, and whether the limits sit at the Hermite-Simpson midpoints too
    (``midpoints``: a push-off with a free or shorted drive, see :meth:`of`)."""

    digest: str
    n_phases: int
    method: str
    degree: int
    intervals: tuple[int, ...]
    locked: int = 0
    midpoints: bool = False

    @classmethod
    def of(cls, problem: Problem, tr: Transcription) -> "Shape":
        ints = tr.per_phase(len(problem.phases))
        deg = tr.degree if tr.method == "legendre-gauss-radau" else 3
        F = problem.faults
        # While the latches are open the ring only pushes: the axial load >= 0 has no margin (the
        # push fades out to zero at the release). A free or shorted drive, whose torque is no
        # command, bends the load between the knots (measured on a 0.1 m/s push-off of 12 t with a
        # shorted drive: 13, 5.5 and 5.0 N of pull at a midpoint with 20, 30 and 40 intervals, the
        # verification allowing 3 N), so there the limits are imposed at the midpoints too, where
        # the dynamics are.
        midpoints = bool(np.any(~F.commanded & ~F.locked)) and any(ph.push_only for ph in problem.phases)
        return cls(problem.params.digest(), len(problem.phases), tr.method, deg, ints, int(F.locked.sum()),
                   midpoints)


def point_function(p: Params, settings: Settings) -> tuple[ca.Function, ca.Function]:
    """(x, a, tau, payload) -> (xdot, scaled residual (6,)) and (x, a, payload) -> the scaled
    point limits of :mod:`planner.limits` (N_PATH,), SX."""
    s = settings["scaling"]
    x, a, tau = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    pl = ca.SX.sym("payload", PAYLOAD_SIZE)
    q, w = x[0:6], x[6:12]
    xdot = ca.vertcat(kin.pose_rate(q, w), a)
    r = dyn.dynamics_residual(p, q, w, a, tau, ca.DM.zeros(6), pl)
    r = ca.vertcat(r[0:3] / s["force"], r[3:6] / s["moment"])
    cb, cr = kin.cone_cosines(p, q)
    il = dyn.interface_load(p, q, w, a, pl)
    Q = {"L": kin.leg_lengths(p, q), "alpha_dot": kin.input_rates(p, q, w), "cos_base": cb, "cos_ring": cr,
         "det": dyn.singularity_measure(p, q), "force": il[0:3], "moment": il[3:6]}
    path = lim_.path_expression(p, Q)
    return (ca.Function("point", [x, a, tau, pl], [xdot, r], ["x", "a", "tau", "payload"], ["xdot", "residual"]),
            ca.Function("path", [x, a, pl], [path], ["x", "a", "payload"], ["path"]))


def drive_torque(p: Params, x, u, damping, reaction):
    """The torque (6,) [N m] each drive gives at a state x = (q, w) (12,) under its command u
    (6,): u - damping * alpha_dot(x) + reaction (models/MODEL.md, "Failed drives"); damping
    (6,) [N m s/rad] is a shorted drive's back-EMF damping (zero elsewhere), reaction (6,) a
    locked drive's brake reaction (zero elsewhere); a drive that gives no command has u = 0.
    CasADi expressions (SX or MX)."""
    return u - damping * kin.input_rates(p, x[0:6], x[6:12]) + reaction


def recovery_ramp(t: np.ndarray, recovery_time: float) -> np.ndarray:
    """Share of the back-off imposed at times t (M,) [s]: 0 at the start, linear to 1 at
    ``recovery_time`` and after (1 everywhere when it is 0)."""
    if recovery_time <= 0:
        return np.ones_like(np.asarray(t, float))
    return np.clip(np.asarray(t, float) / recovery_time, 0.0, 1.0)


def relaxed(tight: np.ndarray, hard: np.ndarray, violated: np.ndarray, ramp: np.ndarray) -> np.ndarray:
    """Bounds (M, n) at M points: ``tight`` (n,) where the start keeps it; where the start
    violates it (``violated`` (n,), within the ``hard`` (n,) limit) the hard bound at the start,
    the tight one faded in by ``ramp`` (M,)."""
    out = np.tile(tight, (len(ramp), 1))
    if np.any(violated):
        h, t = hard[violated], tight[violated]
        out[:, violated] = h + (t - h) * ramp[:, None]
    return out


class CollocationNLP:
    """The NLP of one :class:`Shape`, with its solver, built once and solved many times.

    ``layout`` places its variables and constraints; ``derivatives`` holds the CasADi
    Functions f_g (x, p) -> (f, g), grad_f, jac_g and hess_lag (upper triangle) given to the
    backend; :meth:`solve` returns the backend's :class:`~planner.backends.BackendResult`.
    """

    def __init__(self, params: Params, shape: Shape, settings: Settings):
        t0 = time.perf_counter()
        self.params, self.shape, self.settings = params, shape, settings
        nlp_s = settings["nlp"]
        P = shape.n_phases
        hs = shape.method == "hermite-simpson"
        d = 2 if hs else shape.degree  # points per interval after its start
        taus = np.array([0.0, 0.5, 1.0]) if hs else np.array([0.0] + ca.collocation_points(d, "radau"))
        # Limits at the nodes: HS knots (midpoints are checked by the verification), every LGR
        # collocation point.
        at_midpoints = nlp_s["path_at_midpoints"] or shape.midpoints
        own_path = [1, 2] if hs and at_midpoints else ([2] if hs else list(range(1, d + 1)))
        n_def = 24 if hs else 12 * d
        n_iv = sum(lim.size for lim in lim_.interval_limits())
        k = shape.locked
        self.layout = L = Layout(shape.intervals, taus, n_def, N_PATH, own_path,
                                 Scales.from_settings(settings["scaling"]), n_iv, n_lock=k)
        Ni = L.n_int
        self.n_fault = 6 + 6 * k  # the drives: damping (6), the k x 6 selection of the locked legs
        self.np_ = PAYLOAD_SIZE * P + Ni + 2 + self.n_fault  # the payload of each phase, the mesh, the weights, the drives

        E, JE, HE, E0, JE0, HE0, GE = self._element_functions(params, hs, d, own_path)
        # The point limits at a start state under a torque (the twist rate from the forward
        # dynamics): which limits a start lies inside the back-off of (bounds relaxed there).
        xs, us, ps = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
        a_s = dyn.forward_dynamics_pose(params, xs[0:6], xs[6:12], us, ca.DM.zeros(6), ps)
        self._start_path = ca.Function("start_path", [xs, us, ps], [point_function(params, settings)[1](xs, a_s, ps)])
        self._rates = ca.Function("rates", [xs], [kin.input_rates(params, xs[0:6], xs[6:12])])
        assert E.size1_out(0) == L.n_c and E0.size1_out(0) == L.n_c0
        idx, idx0 = L.element_index, L.start_index
        mapping = nlp_s["map"]

        V = ca.MX.sym("V", L.nv)
        Pv = ca.MX.sym("p", self.np_)
        npl = PAYLOAD_SIZE * P
        PLP, frac, wts = ca.reshape(Pv[0:npl], PAYLOAD_SIZE, P), Pv[npl:npl + Ni], Pv[npl + Ni:npl + Ni + 2]
        FP = Pv[npl + Ni + 2:]
        pl = PLP[:, 0]  # the start point's: its phase's
        nz = idx.shape[0]
        Z = ca.reshape(V[idx.ravel(order="F").tolist()], nz, Ni)
        z0 = V[idx0.tolist()]
        PL = PLP[:, L.phase_of_interval.tolist()]  # each element's: its phase's
        W = ca.repmat(wts, 1, Ni)
        FPm = ca.repmat(FP, 1, Ni)
        C, Fo, Jt = E.map(Ni, mapping)(Z, frac.T, PL, W, FPm)
        c0 = E0(z0, pl, FP)
        VT = V[L.T_index.tolist()]
        Ttot = ca.sum1(VT) * L.scales.horizon
        li = L.link_intervals
        links = V[L.interval_T_index[li + 1].tolist()] - V[L.interval_T_index[li].tolist()]
        g_raw = ca.vertcat(c0, ca.vec(C), links, Ttot)
        g = g_raw[np.argsort(L.raw_rows).tolist()]  # raw row of each stagewise row
        f = ca.sum2(Fo) + wts[1] * ca.sum1(VT)
        assert g.numel() == L.ng
        self._torque_integral = ca.Function("torque_integral", [V, Pv], [ca.sum2(Jt)])

        # Jacobian of g: element blocks placed by their rows and columns (no overlaps), the
        # links (+-1) and the total duration (the horizon scale) constant.
        sJ, sJ0 = JE.sparsity_out(0), JE0.sparsity_out(0)
        rJ, cJ = (np.array(v) for v in sJ.get_triplet())
        rJ0, cJ0 = (np.array(v) for v in sJ0.get_triplet())
        raw = [rJ0, *[L.n_c0 + i * L.n_c + rJ for i in range(Ni)], L.raw_link, L.raw_link, np.full(P, L.ng - 1)]
        rows = [L.raw_rows[r] for r in raw]
        cols = [idx0[cJ0], *[idx[cJ, i] for i in range(Ni)], L.interval_T_index[li + 1], L.interval_T_index[li],
                L.T_index]
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        spJ, mapJ = ca.Sparsity.triplet(L.ng, L.nv, rows.tolist(), cols.tolist(), True)
        JEm = JE.map(Ni, mapping)(Z, frac.T, PL, W, FPm)
        vals = ca.vertcat(JE0(z0, pl, FP).nz[:], JEm.nz[:], ca.DM.ones(len(li)), -ca.DM.ones(len(li)),
                          ca.DM.ones(P) * L.scales.horizon)
        inv = np.empty(len(mapJ), dtype=int)
        inv[np.array(mapJ)] = np.arange(len(mapJ))
        jac = ca.MX(spJ, vals[inv.tolist()])
        jac_g = ca.Function("nlp_jac_g", [V, Pv], [g, jac], ["x", "p"], ["g", "jac_g_x"])

        # Hessian of the Lagrangian (upper triangle): element blocks summed where they share
        # variables. An element's local order need not be the global one: each entry goes to
        # (min, max) of its global indices (the blocks are symmetric).
        sH, sH0 = HE.sparsity_out(0), HE0.sparsity_out(0)
        rH, cH = (np.array(v) for v in sH.get_triplet())
        rH0, cH0 = (np.array(v) for v in sH0.get_triplet())
        gr = np.concatenate([idx0[rH0], *[idx[rH, i] for i in range(Ni)]])
        gc = np.concatenate([idx0[cH0], *[idx[cH, i] for i in range(Ni)]])
        rows, cols = np.minimum(gr, gc), np.maximum(gr, gc)
        spH, mapH = ca.Sparsity.triplet(L.nv, L.nv, rows.tolist(), cols.tolist(), True)
        S = ca.DM.triplet(np.array(mapH).tolist(), list(range(len(mapH))), ca.DM.ones(len(mapH)),
                          spH.nnz(), len(mapH))
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", L.ng)
        lam0 = lam_g[0:L.n_c0]
        lamC = ca.reshape(lam_g[L.raw_rows[L.n_c0:L.n_c0 + L.n_c * Ni].tolist()], L.n_c, Ni)
        HEm = HE.map(Ni, mapping)(Z, frac.T, PL, W, FPm, lamC, ca.repmat(lam_f, 1, Ni))
        hvals = ca.mtimes(S, ca.vertcat(HE0(z0, pl, FP, lam0).nz[:], HEm.nz[:]))
        hess = ca.MX(spH, hvals)
        hess_lag = ca.Function("nlp_hess_l", [V, Pv, lam_f, lam_g], [hess],
                               ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

        # Gradient of the objective: element gradients summed, plus the linear time term.
        sG = GE.sparsity_out(0)
        rG = np.array(sG.get_triplet()[0])
        grows = np.concatenate([idx[rG, i] for i in range(Ni)])
        SG = ca.DM.triplet(grows.tolist(), list(range(len(grows))), ca.DM.ones(len(grows)), L.nv, len(grows))
        GEm = GE.map(Ni, mapping)(Z, frac.T, PL, W, FPm)
        tsel = ca.DM.triplet(L.T_index.tolist(), [0] * P, ca.DM.ones(P), L.nv, 1)
        grad = ca.mtimes(SG, GEm.nz[:]) + tsel * wts[1]
        grad_f = ca.Function("nlp_grad_f", [V, Pv], [f, grad], ["x", "p"], ["f", "grad_f_x"])

        self.derivatives = {"f_g": ca.Function("nlp_f_g", [V, Pv], [f, g], ["x", "p"], ["f", "g"]),
                            "grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}
        be = backend(settings["solver"]["backend"])
        self.backend_name = be.name
        self._solve = be.build({"x": V, "p": Pv, "f": f, "g": g}, self.derivatives, settings[be.name])
        self.build_time = time.perf_counter() - t0
        log.info("built %s: %d variables, %d constraints in %.3f s", shape, L.nv, L.ng, self.build_time)

    # -- elements -----------------------------------------------------------------------
    def _element_functions(self, p: Params, hs: bool, d: int, own_path: list[int]):
        """SX functions of one interval (element) and of the start point, with their exact
        Jacobians and Hessians: the NLP's derivatives are these blocks, placed and summed.

        Element variables z (scaled): T of its phase, x and a at its d + 1 points, torques at
        its two knots, the locked legs' reactions at its d + 1 points. Outputs: constraints c = (collocation defects, dynamics residuals at points
        1..d, path at ``own_path``, the interval limits of :mod:`planner.limits`, the locked legs'
        input rates at points 1..d), the objective term and the torque integral. The torque in
        the dynamics at a point is :func:`drive_torque` there, from the NLP parameters ``drives``
        (damping (6), the k x 6 selection of the locked legs, column-major).
        """
        sc = self.settings["scaling"]
        L = self.layout
        n_ctrl = 2
        k = L.n_lock
        zT = ca.SX.sym("T")
        zX, zA, zU = ca.SX.sym("X", 12, d + 1), ca.SX.sym("A", 6, d + 1), ca.SX.sym("U", 6, n_ctrl)
        zR = ca.SX.sym("R", k, d + 1)
        z = ca.vertcat(zT, ca.vec(zX), ca.vec(zA), ca.vec(zU), ca.vec(zR))
        frac, pl, wts = ca.SX.sym("frac"), ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("weights", 2)
        drives = ca.SX.sym("drives", self.n_fault)
        damping, select = drives[0:6], ca.reshape(drives[6:6 + 6 * k], k, 6)

        def torque_at(x, u, r):
            """What enters the dynamics at a point: the drives' torque there (scaled reactions r)."""
            reaction = ca.mtimes(select.T, L.scales.u[0] * r) if k else ca.DM.zeros(6)
            return drive_torque(p, x, u, damping, reaction)

        X = ca.diag(ca.DM(L.scales.x)) @ zX
        A = ca.diag(ca.DM(L.scales.a)) @ zA
        Uc = ca.diag(ca.DM(L.scales.u)) @ zU
        # The torque is linear on each interval (its knot values): the linear interpolation the
        # reply declares between samples is then exactly the control the NLP used.
        U = ca.horzcat(*[Uc[:, 0] + float(tj) * (Uc[:, 1] - Uc[:, 0]) for tj in L.taus])
        h = zT * L.scales.horizon * frac
        pt, pth = point_function(p, self.settings)
        Tau = [torque_at(X[:, j], U[:, j], zR[:, j]) for j in range(d + 1)]
        F = ca.horzcat(*[pt(X[:, j], A[:, j], Tau[j], pl)[0] for j in range(d + 1)])
        xsd = ca.diag(ca.DM(1.0 / L.scales.x))
        if hs:
            simpson = X[:, 2] - X[:, 0] - h / 6 * (F[:, 0] + 4 * F[:, 1] + F[:, 2])
            hermite = X[:, 1] - 0.5 * (X[:, 0] + X[:, 2]) - h / 8 * (F[:, 0] - F[:, 2])
            defects = ca.vertcat(xsd @ simpson, xsd @ hermite)
        else:
            D = _lagrange_derivative(L.taus)
            defects = ca.vec(xsd @ (X @ ca.DM(D[1:, :].T) - h * F[:, 1:]))
        resid = [pt(X[:, j], A[:, j], Tau[j], pl)[1] for j in range(1, d + 1)]
        path = [pth(X[:, j], A[:, j], pl) for j in own_path]
        ivl = lim_.interval_expression(p, {"u0": Uc[:, 0], "u1": Uc[:, 1], "h": h})
        # The locked legs' input rates held at zero (scaled by the speed limit).
        lock = [ca.mtimes(select, kin.input_rates(p, X[0:6, j], X[6:12, j])) / p.alpha_dot_max
                for j in range(1, d + 1)] if k else []
        # One node per subexpression (the drives' law and the residual share each point's leg
        # matrix): the derivative blocks below are taken of the merged graph.
        c = ca.cse(ca.vertcat(defects, *resid, *path, ivl, *lock))
        seg = ca.DM(np.diff(L.taus))
        ua, ub = U[:, :-1], U[:, 1:]
        Jt = h / 3 * ca.dot(seg, ca.sum1(ua * ua + ua * ub + ub * ub).T)
        fo = wts[0] * Jt / sc["objective"]
        lam, sig = ca.SX.sym("lam", c.numel()), ca.SX.sym("sigma")
        ins, names = [z, frac, pl, wts, drives], ["z", "frac", "payload", "weights", "drives"]
        E = ca.Function("element", ins, [c, fo, Jt], names, ["c", "f", "J"])
        GE = ca.Function("element_grad", ins, [ca.gradient(fo, z)], names, ["grad"])
        JE = ca.Function("element_jac", ins, [ca.jacobian(c, z)], names, ["jac"])
        H = ca.triu(ca.hessian(sig * fo + ca.dot(lam, c), z)[0])
        HE = ca.Function("element_hess", ins + [lam, sig], [H], names + ["lam", "sigma"], ["hess"])
        # The start point: dynamics residual and path constraints at t = 0.
        x0, a0, u0 = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("u", 6)
        r0 = ca.SX.sym("r", L.n_lock)
        z0 = ca.vertcat(x0, a0, u0, r0)
        X0 = ca.DM(L.scales.x) * x0
        A0 = ca.DM(L.scales.a) * a0
        U0 = ca.DM(L.scales.u) * u0
        c0 = ca.cse(ca.vertcat(pt(X0, A0, torque_at(X0, U0, r0), pl)[1], pth(X0, A0, pl)))
        lam0 = ca.SX.sym("lam", c0.numel())
        E0 = ca.Function("start", [z0, pl, drives], [c0], ["z", "payload", "drives"], ["c"])
        JE0 = ca.Function("start_jac", [z0, pl, drives], [ca.jacobian(c0, z0)], ["z", "payload", "drives"], ["jac"])
        HE0 = ca.Function("start_hess", [z0, pl, drives, lam0], [ca.triu(ca.hessian(ca.dot(lam0, c0), z0)[0])],
                          ["z", "payload", "drives", "lam"], ["hess"])
        fns = (E, JE, HE, E0, JE0, HE0, GE)
        mode = jit_mode(self.settings["nlp"]["jit"])
        self.compiled_blocks = 0
        self._compiling: list = []  # shared objects of the blocks still interpreted ("background")
        if mode != "off":
            # Every block compiled, the constraints and objective (E, E0) as well: the backend
            # takes the NLP's derivatives from the blocks only (no_nlp_grad), never by
            # differentiating through E. In "background" mode the blocks not yet cached are
            # evaluated interpreted (and compiled for the next build).
            out = [compiled(f, self.settings, wait=mode == "wait") for f in fns]
            self.compiled_blocks = sum(o is not None for o in out)
            if mode == "background":
                self._compiling = [compiled_path(f, self.settings) for o, f in zip(out, fns) if o is None]
            fns = tuple(o if o is not None else f for o, f in zip(out, fns))
        return fns

    def compiled_since(self) -> bool:
        """Whether blocks this NLP evaluates interpreted ("background" mode) are all compiled
        by now: a rebuild of the shape (about 0.5 s) would then run on compiled code."""
        return bool(self._compiling) and all(so.exists() for so in self._compiling)

    def torque_integral(self, v, pvec) -> float:
        """Integral of tau^T tau of the decision vector [N^2 m^2 s]."""
        return float(self._torque_integral(v, pvec))

    # -- bounds -------------------------------------------------------------------------
    def bounds(self, problem: Problem, frac: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbx, ubx, lbg, ubg) for a problem of this shape on the mesh ``frac`` (Ni,) (default uniform).

        Every end at rest (each phase's end) is an equilibrium: twist and twist rate zero, so
        that its torque is the holding torque. The first knot's torque is the problem's
        ``start_torque`` when it has one. Limits are tightened by the margins (interpolation and
        loop back-off); a limit the start lies inside the back-off of is relaxed to its hard
        value at the start and tightened again over ``margins.recovery_time`` (the times along
        each phase counted at its shortest horizon, never later than the real ones).
        """
        p = problem.params
        inf = math.inf
        L = self.layout
        s = L.scales
        Np = L.n_points
        ms = self.settings["margins"]
        frac = np.full(L.n_int, 1.0) / np.repeat(L.intervals, L.intervals) if frac is None else np.asarray(frac)
        lbx, ubx = np.full(L.nv, -inf), np.full(L.nv, inf)
        for k, ph in enumerate(problem.phases):  # on each phase's first copy; the links carry them
            lbx[L.T_index[k]], ubx[L.T_index[k]] = ph.duration_min / s.horizon, ph.duration_max / s.horizon
        Xl = np.full((Np, 12), -inf)
        Xu = np.full((Np, 12), inf)
        Xl[0] = Xu[0] = problem.x0
        Al = np.full((Np, 6), -inf)
        Au = np.full((Np, 6), inf)
        for k, e in enumerate(L.phase_end_points()):
            ph = problem.phases[k]
            Xl[e, :6], Xu[e, :6] = ph.end_lb, ph.end_ub
            Xl[e, 6:] = 0.0 if ph.end_velocity_lb is None else ph.end_velocity_lb
            Xu[e, 6:] = 0.0 if ph.end_velocity_ub is None else ph.end_velocity_ub
            # At rest an equilibrium; at a release the push has faded out (one twist rate there
            # serves the phases on either side: the payload's dynamics are then the same).
            Al[e], Au[e] = 0.0, 0.0
        # Keep the Euler angles inside the chart (pitch away from +-pi/2).
        pb = self.settings["nlp"]["pitch_bound"]
        Xl[:, 4] = np.maximum(Xl[:, 4], -pb)
        Xu[:, 4] = np.minimum(Xu[:, 4], pb)
        lbx[L.x_index], ubx[L.x_index] = Xl / s.x, Xu / s.x
        lbx[L.a_index], ubx[L.a_index] = Al / s.a, Au / s.a
        t_low = L.times(np.array([ph.duration_min for ph in problem.phases]), frac)
        ramp = recovery_ramp(t_low, ms["recovery_time"])
        tau0 = None if problem.start_torque is None else np.asarray(problem.start_torque, float)
        tight_u = lim_.knot_bound(p, problem.constraints, ms)
        scale = problem.faults.limit_scale  # per drive: 1, a weak drive's torque_scale (inf: see _drive_bounds)
        if math.isfinite(tight_u):
            hard_u = lim_.knot_bound(p, problem.constraints, None)
            viol = np.zeros(6, dtype=bool) if tau0 is None else np.abs(tau0) > tight_u * scale
            bound = relaxed(tight_u * scale, hard_u * scale, viol, ramp[L.u_points]) / s.u
            lbx[L.u_index], ubx[L.u_index] = -bound, bound
        if tau0 is not None:
            lbx[L.u_index[0]] = ubx[L.u_index[0]] = tau0 / s.u
        lbg, ubg = np.zeros(L.ng), np.zeros(L.ng)
        lt, ut = lim_.path_bounds(p, problem.constraints, ms)
        lh, uh = lim_.path_bounds(p, problem.constraints, None)
        pl0 = self.parameters(problem, frac)[0:PAYLOAD_SIZE]  # the payload of the first phase
        tau_start = np.zeros(6) if tau0 is None else tau0
        if problem.faults:  # what the drives give at the start (a locked leg's reaction unknown: 0)
            tau_start = (np.where(problem.faults.commanded, tau_start, 0.0)
                         - problem.faults.damping(p) * input_rates(p, problem.start_pose, problem.start_velocity))
        g0 = np.array(self._start_path(problem.x0, tau_start, pl0)).ravel()
        rp = ramp[L.path_points]
        lbg[L.g_path_index] = relaxed(lt, lh, g0 < lt, rp)
        ubg[L.g_path_index] = relaxed(ut, uh, g0 > ut, rp)
        # Latches open: the ring can only push (axial interface load >= 0) in push-only phases
        # (physics, not a limit: imposed whatever the request's switches).
        ax = lim_.path_layout()["axial"].start
        push = np.array([problem.phases[k].push_only for k in L.point_phase()[L.path_points]])
        if push.any():
            rows = L.g_path_index[push, ax]
            lbg[rows] = np.maximum(lbg[rows], 0.0)
        il, iu = lim_.interval_bounds(p, problem.constraints, ms, scale)
        lbg[L.g_interval_index], ubg[L.g_interval_index] = il, iu
        if problem.total_duration is None:
            lbg[L.total_row], ubg[L.total_row] = -inf, inf
        else:
            lbg[L.total_row], ubg[L.total_row] = problem.total_duration
        if problem.faults:
            self._drive_bounds(problem, lbx, ubx, lbg, ubg)
        return lbx, ubx, lbg, ubg

    def _drive_bounds(self, problem: Problem, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray,
                      ubg: np.ndarray) -> None:
        """The bounds failed drives set, in place (physics, whatever the request's switches): a
        drive that gives no command has zero knot torques (its torque is the law of
        :func:`drive_torque`), from t = 0 on (the start torque is a commanded drive's); a locked
        leg's input rate is zero at every point after the start (the lock rows) and its
        reaction within the brake's holding torque, kept the torque's margins inside (the
        reaction follows the corrections of the drives left as a drive's torque does)."""
        L, F, ms = self.layout, problem.faults, self.settings["margins"]
        brake = problem.params.brake_torque * (1 - ms["limit"] - ms["torque"]) / L.scales.u[0]
        zero = ~F.commanded
        lbx[L.u_index[:, zero]] = ubx[L.u_index[:, zero]] = 0.0
        lbx[L.r_index], ubx[L.r_index] = -brake, brake
        lbg[L.g_lock_index] = ubg[L.g_lock_index] = 0.0

    def parameters(self, problem: Problem, frac: np.ndarray) -> np.ndarray:
        """The NLP parameter vector: the payload of each phase (zero where it is not carried),
        mesh fractions, objective weights, then the drives' (:meth:`drive_parameters`)."""
        pl = np.asarray(problem.payload, float)
        per_phase = [pl if ph.payload else np.zeros_like(pl) for ph in problem.phases]
        return np.concatenate([*per_phase, frac, [problem.weight_torque, problem.weight_time],
                               self.drive_parameters(problem)])

    def drive_parameters(self, problem: Problem) -> np.ndarray:
        """The drives' NLP parameters (n_fault,): each drive's back-EMF damping (6,) [N m s/rad]
        and the k x 6 selection of the locked legs (column-major)."""
        F, k = problem.faults, self.layout.n_lock
        legs = np.flatnonzero(F.locked)
        if len(legs) != k:
            raise ValueError(f"an NLP built for {k} locked drives cannot plan {len(legs)}")
        S = np.zeros((k, 6))
        S[np.arange(k), legs] = 1.0
        return np.concatenate([F.damping(problem.params), S.ravel(order="F")])

    def drive_torques(self, problem: Problem, v: np.ndarray) -> np.ndarray:
        """The torque each drive gives at every point (Np, 6) [N m] of the decision vector ``v``
        (:func:`drive_torque` there: the command linear on each interval, a shorted drive's
        back-EMF law at the point's state, a locked drive's reaction)."""
        L = self.layout
        _, X, _, U = L.unpack(v)
        F = problem.faults
        if not F:
            return U
        rates = np.array(self._rates.map(L.n_points)(X.T)).T
        out = U - F.damping(problem.params)[None, :] * rates
        if L.n_lock:
            out[:, F.locked] += L.reactions(v)
        return out

    def pack(self, problem: Problem, T, X, A, U) -> np.ndarray:
        """A scaled decision vector (nv,) from horizons T (P,), states X (Np, 12), twist rates A
        (Np, 6) and the torque each drive gives at every point U (Np, 6) [N m] (e.g. a plan's):
        the knot torques of the drives that give a command, the locked legs' reactions."""
        L = self.layout
        F = problem.faults
        Uk = np.where(F.commanded, L.knot_controls(U), 0.0)
        return L.pack(T, X, A, Uk, np.asarray(U)[:, F.locked] if L.n_lock else None)

    # -- solve --------------------------------------------------------------------------
    def solve(self, problem: Problem, frac: np.ndarray, guess: np.ndarray, *, deadline: float = math.inf,
              lam_x=None, lam_g=None, fixed_knots: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[BackendResult, dict[str, np.ndarray]]:
        """Run the backend from ``guess`` (scaled vector) until ``deadline`` (time.monotonic);
        returns its result and the bounds and parameters it was given (lbx, ubx, lbg, ubg, p).

        fixed_knots : (knot indices (K,), torques (K, 6) [N m]) held at those values (bounds
        lb = ub), e.g. the continued plan's torque on [0, start.hold]."""
        lbx, ubx, lbg, ubg = self.bounds(problem, frac)
        pvec = self.parameters(problem, frac)
        L = self.layout
        if fixed_knots is not None:
            idx, U = fixed_knots
            cmd = problem.faults.commanded  # a failed drive's knots stay what its fault makes them
            cols = L.u_index[idx][:, cmd]
            lbx[cols] = ubx[cols] = np.asarray(U, float)[:, cmd] / L.scales.u[cmd]
        x0 = np.clip(guess, lbx, ubx)
        x0[L.interval_T_index] = x0[L.T_index][L.phase_of_interval]  # the linked copies agree
        res = self._solve(x0=x0, p=pvec, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                          lam_x0=lam_x, lam_g0=lam_g, deadline=deadline)
        return res, {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": pvec}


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
