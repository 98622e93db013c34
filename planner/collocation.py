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

A floating base (a problem's ``base``: the active vehicle as a free body, models/MODEL.md "A
floating base") is its own shape (:class:`FloatingShape` in :attr:`Shape.base`), built by the
same assembly from other blocks. The planned state stays the relative pose and twist (q, w)
(what the encoders measure) with B's attitude in I (psi_B, theta_B, phi_B), R_IB = Rz Ry Rx, zero
at t = 0, as three more states; B's twist is eliminated by the stack's momentum, exactly: planned
in the frame of the stack's centre of mass the linear momentum is zero (the relative motion does
not see a uniform velocity), and the angular momentum about that centre is a constant H_I of the
motion, in B axes R_IB^T H_I; with the state it gives B's twist (:func:`models.two_body.momentum_form`,
the twist rate a relative, the interface loads from the payload's absolute acceleration). H_I is a
per-interval copy (:mod:`planner.layout`): fixed by its bounds to the start's momentum, or, in a
phase after a release (the payload leaves with its own momentum), a decision value linked at the
release knot to the momentum of what stays, evaluated on the release state (:func:`release_function`).
The active vehicle's limits (:data:`planner.limits.BASE_LIMITS`) are rows only when the base gives
their values, which are NLP parameters like its mass properties (appended after the others).

Failed drives (a problem's ``faults``, models/MODEL.md "Failed drives") make a shape of their own
(:attr:`Shape.drives`): a healthy problem keeps the NLP it had before drives could fail, to the
bit. What enters the dynamics at a point is :func:`drive_torque` of the knot torques and the
point's state: the commanded torque (the knot values, linear on the interval: zero, by bounds,
for a drive that gives no command), minus each shorted drive's back-EMF damping times its input
rate at that point, plus each locked drive's brake reaction. weak, free and shorted share one
NLP: their per-drive bounds (a weak drive's scaled limits, the knot torques of the others fixed
at zero) and the damping (an NLP parameter, zero for a healthy drive) change, not its size. A
shape with k locked legs (:attr:`Shape.locked`) adds k rows at every collocation point after the
start, the locked legs' input rates held at zero (the velocity-level constraint A_i w = 0; the
start's is zero, or the request is refused), and the reactions as k decision values at every
point (models/MODEL.md "Failed drives" has why not the knot torques, linear on each interval);
which legs they are is an NLP parameter (a k x 6 selection), so one built NLP serves every
choice of k locked legs. The drives' parameters come after every other (a floating base's
included). With a floating base the same torque enters the two-body residual, and a lock row is
the same relative kinematics (the rate of a leg's length does not see B move).
"""
from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time

import casadi as ca
import numpy as np

from models import BASE_SIZE, PAYLOAD_SIZE, Params
from models import dynamics as dyn
from models import kinematics as kin
from models import two_body as tb

from . import limits as lim_
from .backends import BackendResult, backend
from .config import Settings
from .layout import Layout, Scales
from .jit import compiled, compiled_path, jit_mode
from .limits import N_PATH
from .problem import Problem, Transcription, drive_rates, release_phases

__all__ = ["Shape", "FloatingShape", "CollocationNLP", "point_function", "floating_point_function", "release_function",
           "drive_torque", "BASE_PARAMETERS", "base_parameters", "recovery_ramp", "relaxed"]

BASE_PARAMETERS = BASE_SIZE + 2  # a floating base's NLP parameters: its mass properties, its two limits' values

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class FloatingShape:
    """What a floating base adds to a shape: the active vehicle's limits imposed (names of
    :data:`planner.limits.BASE_LIMITS`, in its order) and the phases that start at a release
    (their momentum a decision value, :func:`planner.problem.release_phases`)."""

    limits: tuple[str, ...]
    released: tuple[int, ...]

    @classmethod
    def of(cls, problem: Problem) -> "FloatingShape | None":
        """The floating part of a problem's shape (None without a base)."""
        if problem.base is None:
            return None
        return cls(tuple(lim.name for lim in lim_.base_limits_on(problem.base)), release_phases(problem.phases))


@dataclasses.dataclass(frozen=True)
class Shape:
    """What fixes the NLP: parameter digest, phase count, method, degree, intervals per phase,
    a floating base's part (None: B inertial), whether drives failed (``drives``: the drives'
    law in the NLP), the number of locked drives, and whether the limits sit at the
    Hermite-Simpson midpoints too (``midpoints``: a push-off with a free or shorted drive, see
    :meth:`of`)."""

    digest: str
    n_phases: int
    method: str
    degree: int
    intervals: tuple[int, ...]
    base: FloatingShape | None = None
    drives: bool = False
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
        return cls(problem.params.digest(), len(problem.phases), tr.method, deg, ints, FloatingShape.of(problem),
                   bool(F), int(F.locked.sum()), midpoints)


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
    il = dyn.interface_load(p, q, w, a, pl)
    path = lim_.path_expression(p, _point_quantities(p, q, w, il))
    return (ca.Function("point", [x, a, tau, pl], [xdot, r], ["x", "a", "tau", "payload"], ["xdot", "residual"]),
            ca.Function("path", [x, a, pl], [path], ["x", "a", "payload"], ["path"]))


def _point_quantities(p: Params, q, w, il) -> dict:
    """What the mechanism's point limits read at pose q and twist w, with the interface load il (6,)."""
    cb, cr = kin.cone_cosines(p, q)
    return {"L": kin.leg_lengths(p, q), "alpha_dot": kin.input_rates(p, q, w), "cos_base": cb, "cos_ring": cr,
            "det": dyn.singularity_measure(p, q), "force": il[0:3], "moment": il[3:6]}


def base_parameters(problem: Problem) -> np.ndarray:
    """A floating base's NLP parameters (BASE_PARAMETERS,): its mass-property 10-vector, then the
    values of its rate and attitude-change limits [rad/s, rad] (1 where off: no row reads them)."""
    b = problem.base
    return np.concatenate([b.vector(), [b.rate_max or 1.0, b.angle_max or 1.0]])


def _base_motion(p: Params, x, a, tau, pl, momentum, bp):
    """The momentum elimination at one point: (residual (6,) [N, N m], nu (6,), nu_dot (6,),
    R_IB (3, 3)) from x = (q, w, B's attitude), the twist rate a, the torques, the payload, the
    stack's angular momentum in I (3,) and the base parameters (BASE_PARAMETERS,)."""
    q, w, att = x[0:6], x[6:12], x[12:15]
    R = kin.rotation(att)
    h = ca.vertcat(ca.DM.zeros(3), ca.mtimes(R.T, momentum))  # (P, H) in B axes, centre-of-mass frame
    r, nu, nu_dot = tb.momentum_form(p, q, w, a, h, tau, pl, bp[0:BASE_SIZE])
    return r, nu, nu_dot, R


def floating_point_function(p: Params, settings: Settings, base_limits: tuple[str, ...]) -> ca.Function:
    """A floating base's point (module docstring), SX, built once for every output:
    (x (15) = (q, w, B's attitude in I), a (6), tau (6), payload (10), momentum (3): the stack's
    angular momentum in I [N m s], base (BASE_PARAMETERS,)) -> (xdot (15), scaled residual (6),
    scaled path (N_PATH + len(base_limits),): the mechanism's point limits, the interface loads
    from the payload's absolute acceleration, then the active vehicle's ``base_limits``; nu (6):
    B's twist in the stack's centre-of-mass frame, B axes)."""
    s = settings["scaling"]
    x, a, tau = ca.SX.sym("x", 15), ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    pl, hm, bp = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("momentum", 3), ca.SX.sym("base", BASE_PARAMETERS)
    q, w = x[0:6], x[6:12]
    r, nu, nu_dot, R = _base_motion(p, x, a, tau, pl, hm, bp)
    xdot = ca.vertcat(kin.pose_rate(q, w), a, tb.base_pose_rate(ca.vertcat(ca.DM.zeros(3), x[12:15]), nu)[3:6])
    r = ca.vertcat(r[0:3] / s["force"], r[3:6] / s["moment"])
    Q = _point_quantities(p, q, w, tb.interface_load_absolute(p, q, w, a, nu, nu_dot, pl))
    Q.update(Omega=nu[3:6], R_IB=R, rate_max=bp[BASE_SIZE], angle_max=bp[BASE_SIZE + 1])
    path = ca.vertcat(lim_.path_expression(p, Q), lim_.base_path_expression(base_limits, Q))
    outs = ca.cse([xdot, r, path, nu])
    return ca.Function("floating_point", [x, a, tau, pl, hm, bp], outs,
                       ["x", "a", "tau", "payload", "momentum", "base"], ["xdot", "residual", "path", "nu"])


def release_function(p: Params) -> ca.Function:
    """The momentum of what stays at a release (a floating base), SX: (x (15) at the release,
    momentum (3): the stack's angular momentum in I before it, payload (10) carried before,
    payload (10) carried after (zero: the ring alone), base (BASE_PARAMETERS,)) -> the angular
    momentum in I of what stays (3) [N m s], about its own centre of mass.

    The motion is continuous through the release (no impulse: the push has faded out), so B's
    twist there is the one the momentum before implies, and what stays keeps its own momentum
    from then on (the payload leaves with the rest). About its centre of mass that momentum does
    not depend on the frame's uniform velocity, so a centre-of-mass frame of what stays needs no
    other figure."""
    x, hm = ca.SX.sym("x", 15), ca.SX.sym("momentum", 3)
    pl0, pl1, bp = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("payload_after", PAYLOAD_SIZE), ca.SX.sym(
        "base", BASE_PARAMETERS)
    q, w = x[0:6], x[6:12]
    R = kin.rotation(x[12:15])
    nu = tb.base_twist_from_momentum(p, q, w, ca.vertcat(ca.DM.zeros(3), ca.mtimes(R.T, hm)), pl0, bp[0:BASE_SIZE])
    h_after = tb.stack_momentum(p, q, w, nu, pl1, bp[0:BASE_SIZE])[3:6]
    return ca.Function("release", [x, hm, pl0, pl1, bp], [ca.mtimes(R, h_after)],
                       ["x", "momentum", "payload", "payload_after", "base"], ["momentum_after"])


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


def _point_blocks(name: str, z, c, ins: list, names: list[str]) -> tuple[ca.Function, ca.Function, ca.Function]:
    """(c, its Jacobian, the upper triangle of the Hessian of lam . c) in z, as Functions of
    (z, *ins) (and lam): the blocks of rows that sit at one point (the start, a release)."""
    lam = ca.SX.sym("lam", c.numel())
    return (ca.Function(name, [z, *ins], [c], ["z", *names], ["c"]),
            ca.Function(f"{name}_jac", [z, *ins], [ca.jacobian(c, z)], ["z", *names], ["jac"]),
            ca.Function(f"{name}_hess", [z, *ins, lam], [ca.triu(ca.hessian(ca.dot(lam, c), z)[0])],
                        ["z", *names, "lam"], ["hess"]))


def _floating_start_path(p: Params, settings: Settings, fs: FloatingShape) -> ca.Function:
    """A floating base's point limits at a start state under a torque, (x (15), tau, payload,
    momentum (3), base (BASE_PARAMETERS,)) -> path: the twist rate from the momentum form's
    forward dynamics (which limits a start lies inside the back-off of)."""
    x, tau, pl = ca.SX.sym("x", 15), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
    hm, bp = ca.SX.sym("momentum", 3), ca.SX.sym("base", BASE_PARAMETERS)
    R = kin.rotation(x[12:15])
    h = ca.vertcat(ca.DM.zeros(3), ca.mtimes(R.T, hm))
    a = tb.momentum_form_forward_dynamics(p, x[0:6], x[6:12], h, tau, pl, bp[0:BASE_SIZE])[0]
    path = floating_point_function(p, settings, fs.limits)(x, a, tau, pl, hm, bp)[2]
    return ca.Function("start_path", [x, tau, pl, hm, bp], [path])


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
        fs = shape.base  # a floating base's part of the shape (None: B inertial)
        nx = 12 if fs is None else 15  # the state: (q, w), and a floating base's attitude
        n_def = 2 * nx if hs else nx * d
        n_iv = sum(lim.size for lim in lim_.interval_limits())
        n_path = N_PATH if fs is None else N_PATH + len(fs.limits)
        self.layout = L = Layout(shape.intervals, taus, n_def, n_path, own_path,
                                 Scales.from_settings(settings["scaling"], floating=fs is not None), n_iv,
                                 released=None if fs is None else fs.released, n_lock=shape.locked)
        Ni = L.n_int
        # Failed drives: their NLP parameters, each drive's damping (6) and the k x 6 selection
        # of the locked legs (none with six healthy drives).
        self.n_fault = 6 + 6 * shape.locked if shape.drives else 0
        # The payload of each phase, the mesh, the weights (a floating base's parameters, the drives').
        self.np_ = PAYLOAD_SIZE * P + Ni + 2 + (0 if fs is None else BASE_PARAMETERS) + self.n_fault

        xs, us, ps = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
        self._rates = ca.Function("rates", [xs], [kin.input_rates(params, xs[0:6], xs[6:12])])
        if fs is None:
            E, JE, HE, E0, JE0, HE0, GE = self._element_functions(params, hs, d, own_path)
            releases: tuple = ()
            # The point limits at a start state under a torque (the twist rate from the forward
            # dynamics): which limits a start lies inside the back-off of (bounds relaxed there).
            a_s = dyn.forward_dynamics_pose(params, xs[0:6], xs[6:12], us, ca.DM.zeros(6), ps)
            self._start_path = ca.Function("start_path", [xs, us, ps],
                                           [point_function(params, settings)[1](xs, a_s, ps)])
        else:
            E, JE, HE, E0, JE0, HE0, GE, *releases = self._floating_element_functions(params, hs, d, own_path, fs)
            self._start_path = _floating_start_path(params, settings, fs)
            self._momentum_after = release_function(params)
        assert E.size1_out(0) == L.n_c and E0.size1_out(0) == L.n_c0
        idx, idx0 = L.element_index, L.start_index
        mapping = nlp_s["map"]

        V = ca.MX.sym("V", L.nv)
        Pv = ca.MX.sym("p", self.np_)
        npl = PAYLOAD_SIZE * P
        PLP, frac, wts = ca.reshape(Pv[0:npl], PAYLOAD_SIZE, P), Pv[npl:npl + Ni], Pv[npl + Ni:npl + Ni + 2]
        off = npl + Ni + 2
        bp = [] if fs is None else [Pv[off:off + BASE_PARAMETERS]]  # a floating base's parameters, every element's
        dp = [Pv[self.np_ - self.n_fault:]] if self.n_fault else []  # the drives', every element's
        pl = PLP[:, 0]  # the start point's: its phase's
        nz = idx.shape[0]
        Z = ca.reshape(V[idx.ravel(order="F").tolist()], nz, Ni)
        z0 = V[idx0.tolist()]
        PL = PLP[:, L.phase_of_interval.tolist()]  # each element's: its phase's
        W = ca.repmat(wts, 1, Ni)
        def ein() -> list:  # the mapped elements' inputs (fresh nodes per call, as each call had them)
            return [Z, frac.T, PL, W, *[ca.repmat(b, 1, Ni) for b in bp + dp]]

        C, Fo, Jt = E.map(Ni, mapping)(*ein())
        c0 = E0(z0, pl, *bp, *dp)
        VT = V[L.T_index.tolist()]
        Ttot = ca.sum1(VT) * L.scales.horizon
        li = L.link_intervals
        links = V[L.interval_T_index[li + 1].tolist()] - V[L.interval_T_index[li].tolist()]
        # A floating base: the momentum links (+-1, as the horizons') and the release rows.
        hl, ir = L.momentum_link_intervals, L.release_intervals
        hlinks = V[L.h_index[hl + 1].ravel().tolist()] - V[L.h_index[hl].ravel().tolist()]
        if len(ir):
            RL, JRL, HRL = releases
            ZR = ca.reshape(V[L.release_index.T.ravel(order="F").tolist()], L.release_index.shape[1], len(ir))
            rin = [ZR, PLP[:, L.phase_of_interval[ir].tolist()], PLP[:, L.phase_of_interval[ir + 1].tolist()],
                   *[ca.repmat(b, 1, len(ir)) for b in bp]]
            CR = ca.vec(RL.map(len(ir))(*rin))
        else:
            CR = ca.MX(0, 1)
        g_raw = ca.vertcat(c0, ca.vec(C), links, hlinks, CR, Ttot)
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
        JEm = JE.map(Ni, mapping)(*ein())
        vals = [JE0(z0, pl, *bp, *dp).nz[:], JEm.nz[:], ca.DM.ones(len(li)), -ca.DM.ones(len(li)),
                ca.DM.ones(P) * L.scales.horizon]
        if L.floating:  # the momentum links, then the release blocks
            rows += [L.raw_rows[L.raw_hlink.ravel()]] * 2
            cols += [L.h_index[hl + 1].ravel(), L.h_index[hl].ravel()]
            vals += [ca.DM.ones(hl.size * L.nh), -ca.DM.ones(hl.size * L.nh)]
        if len(ir):
            rR, cR = (np.array(v) for v in JRL.sparsity_out(0).get_triplet())
            rows += [L.raw_rows[L.raw_release[k][rR]] for k in range(len(ir))]
            cols += [L.release_index[k][cR] for k in range(len(ir))]
            vals.append(JRL.map(len(ir))(*rin).nz[:])
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        spJ, mapJ = ca.Sparsity.triplet(L.ng, L.nv, rows.tolist(), cols.tolist(), True)
        vals = ca.vertcat(*vals)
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
        gr = [idx0[rH0], *[idx[rH, i] for i in range(Ni)]]
        gc = [idx0[cH0], *[idx[cH, i] for i in range(Ni)]]
        if len(ir):  # a floating base's release blocks
            rHR, cHR = (np.array(v) for v in HRL.sparsity_out(0).get_triplet())
            gr += [L.release_index[k][rHR] for k in range(len(ir))]
            gc += [L.release_index[k][cHR] for k in range(len(ir))]
        gr, gc = np.concatenate(gr), np.concatenate(gc)
        rows, cols = np.minimum(gr, gc), np.maximum(gr, gc)
        spH, mapH = ca.Sparsity.triplet(L.nv, L.nv, rows.tolist(), cols.tolist(), True)
        S = ca.DM.triplet(np.array(mapH).tolist(), list(range(len(mapH))), ca.DM.ones(len(mapH)),
                          spH.nnz(), len(mapH))
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", L.ng)
        lam0 = lam_g[0:L.n_c0]
        lamC = ca.reshape(lam_g[L.raw_rows[L.n_c0:L.n_c0 + L.n_c * Ni].tolist()], L.n_c, Ni)
        HEm = HE.map(Ni, mapping)(*ein(), lamC, ca.repmat(lam_f, 1, Ni))
        hblocks = [HE0(z0, pl, *bp, *dp, lam0).nz[:], HEm.nz[:]]
        if len(ir):
            lamR = ca.reshape(lam_g[L.raw_rows[L.raw_release.ravel()].tolist()], L.nh, len(ir))
            hblocks.append(HRL.map(len(ir))(*rin, lamR).nz[:])
        hvals = ca.mtimes(S, ca.vertcat(*hblocks))
        hess = ca.MX(spH, hvals)
        hess_lag = ca.Function("nlp_hess_l", [V, Pv, lam_f, lam_g], [hess],
                               ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

        # Gradient of the objective: element gradients summed, plus the linear time term.
        sG = GE.sparsity_out(0)
        rG = np.array(sG.get_triplet()[0])
        grows = np.concatenate([idx[rG, i] for i in range(Ni)])
        SG = ca.DM.triplet(grows.tolist(), list(range(len(grows))), ca.DM.ones(len(grows)), L.nv, len(grows))
        GEm = GE.map(Ni, mapping)(*ein())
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
        its two knots, the locked legs' reactions at its d + 1 points (failed drives). Outputs:
        constraints c = (collocation defects, dynamics residuals at points 1..d, path at
        ``own_path``, the interval limits of :mod:`planner.limits`, the locked legs' input rates at
        points 1..d), the objective term and the torque integral. The torque in the dynamics at a
        point is its command, or with failed drives :meth:`_torque_at` there (one more input, the
        NLP parameters ``drives``).
        """
        L = self.layout
        k = L.n_lock
        n_ctrl = 2
        zT = ca.SX.sym("T")
        zX, zA, zU = ca.SX.sym("X", 12, d + 1), ca.SX.sym("A", 6, d + 1), ca.SX.sym("U", 6, n_ctrl)
        zR = ca.SX.sym("R", k, d + 1)
        z = ca.vertcat(zT, ca.vec(zX), ca.vec(zA), ca.vec(zU), *([ca.vec(zR)] if k else []))
        frac, pl, wts = ca.SX.sym("frac"), ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("weights", 2)
        drives = ca.SX.sym("drives", self.n_fault) if self.n_fault else None
        X = ca.diag(ca.DM(L.scales.x)) @ zX
        A = ca.diag(ca.DM(L.scales.a)) @ zA
        Uc = ca.diag(ca.DM(L.scales.u)) @ zU
        # The torque is linear on each interval (its knot values): the linear interpolation the
        # reply declares between samples is then exactly the control the NLP used.
        U = ca.horzcat(*[Uc[:, 0] + float(tj) * (Uc[:, 1] - Uc[:, 0]) for tj in L.taus])
        h = zT * L.scales.horizon * frac
        pt, pth = point_function(p, self.settings)
        Tau = [self._torque_at(p, X[:, j], U[:, j], zR[:, j], drives) for j in range(d + 1)]
        F = ca.horzcat(*[pt(X[:, j], A[:, j], Tau[j], pl)[0] for j in range(d + 1)])
        defects = self._defects(X, F, h, hs)
        resid = [pt(X[:, j], A[:, j], Tau[j], pl)[1] for j in range(1, d + 1)]
        path = [pth(X[:, j], A[:, j], pl) for j in own_path]
        ivl = lim_.interval_expression(p, {"u0": Uc[:, 0], "u1": Uc[:, 1], "h": h})
        c = self._merged(ca.vertcat(defects, *resid, *path, ivl, *self._lock_rows(p, X, range(1, d + 1), drives)))
        extra, extra_names = ([drives], ["drives"]) if self.n_fault else ([], [])
        E, JE, HE, GE = self._element_blocks(z, c, U, h, [z, frac, pl, wts, *extra],
                                             ["z", "frac", "payload", "weights", *extra_names])
        # The start point: dynamics residual and path constraints at t = 0.
        x0, a0, u0, r0 = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("u", 6), ca.SX.sym("r", k)
        z0 = ca.vertcat(x0, a0, u0, *([r0] if k else []))
        X0 = ca.DM(L.scales.x) * x0
        A0 = ca.DM(L.scales.a) * a0
        U0 = ca.DM(L.scales.u) * u0
        c0 = self._merged(ca.vertcat(pt(X0, A0, self._torque_at(p, X0, U0, r0, drives), pl)[1], pth(X0, A0, pl)))
        E0, JE0, HE0 = _point_blocks("start", z0, c0, [pl, *extra], ["payload", *extra_names])
        return self._compiled((E, JE, HE, E0, JE0, HE0, GE))

    def _torque_at(self, p: Params, x, u, r, drives):
        """What enters the dynamics at a point of state x (nx,) under the command u (6,), with r
        (k,) the locked legs' scaled reactions there: u itself with six healthy drives (``drives``
        None: the NLP of a healthy problem is the one planned before drives could fail), else
        :func:`drive_torque` from the NLP parameters ``drives`` (damping (6), the k x 6 selection
        of the locked legs, column-major). SX."""
        if drives is None:
            return u
        k = self.layout.n_lock
        damping, select = drives[0:6], ca.reshape(drives[6:6 + 6 * k], k, 6)
        reaction = ca.mtimes(select.T, self.layout.scales.u[0] * r) if k else ca.DM.zeros(6)
        return drive_torque(p, x[0:12], u, damping, reaction)

    def _lock_rows(self, p: Params, X, points, drives) -> list:
        """The locked legs' input rates at the ``points`` (columns of the states X (nx, d + 1)),
        scaled by the speed limit: the rows held at zero (none without locked legs). The rate of
        a leg's length is relative kinematics: the same with a floating base."""
        k = self.layout.n_lock
        if not k:
            return []
        select = ca.reshape(drives[6:6 + 6 * k], k, 6)
        return [ca.mtimes(select, kin.input_rates(p, X[0:6, j], X[6:12, j])) / p.alpha_dot_max for j in points]

    def _merged(self, c):
        """With failed drives, c with one node per subexpression (``ca.cse``: the drives' law and
        the residual share each point's leg matrix; the derivative blocks are taken of the merged
        graph); without, c as it is (the healthy NLP's graph, unchanged)."""
        return ca.cse(c) if self.n_fault else c

    def _defects(self, X, F, h, hs: bool):
        """The collocation defects of one interval, scaled: states X (nx, d + 1), their rates F
        (nx, d + 1), its length h [s]; Hermite-Simpson (Simpson, Hermite) or Radau."""
        xsd = ca.diag(ca.DM(1.0 / self.layout.scales.x))
        if hs:
            simpson = X[:, 2] - X[:, 0] - h / 6 * (F[:, 0] + 4 * F[:, 1] + F[:, 2])
            hermite = X[:, 1] - 0.5 * (X[:, 0] + X[:, 2]) - h / 8 * (F[:, 0] - F[:, 2])
            return ca.vertcat(xsd @ simpson, xsd @ hermite)
        D = _lagrange_derivative(self.layout.taus)
        return ca.vec(xsd @ (X @ ca.DM(D[1:, :].T) - h * F[:, 1:]))

    def _element_blocks(self, z, c, U, h, ins: list, names: list[str]):
        """The element Functions of constraints c (and the torque objective of the torques U
        (6, d + 1) linear on an interval of length h) in the element variables z: E (c, f, J),
        its Jacobian JE, the Hessian of the Lagrangian HE (upper triangle) and the gradient GE."""
        L = self.layout
        wts = ins[names.index("weights")]
        seg = ca.DM(np.diff(L.taus))
        ua, ub = U[:, :-1], U[:, 1:]
        Jt = h / 3 * ca.dot(seg, ca.sum1(ua * ua + ua * ub + ub * ub).T)
        fo = wts[0] * Jt / self.settings["scaling"]["objective"]
        lam, sig = ca.SX.sym("lam", c.numel()), ca.SX.sym("sigma")
        E = ca.Function("element", ins, [c, fo, Jt], names, ["c", "f", "J"])
        GE = ca.Function("element_grad", ins, [ca.gradient(fo, z)], names, ["grad"])
        JE = ca.Function("element_jac", ins, [ca.jacobian(c, z)], names, ["jac"])
        H = ca.triu(ca.hessian(sig * fo + ca.dot(lam, c), z)[0])
        HE = ca.Function("element_hess", ins + [lam, sig], [H], names + ["lam", "sigma"], ["hess"])
        return E, JE, HE, GE

    def _compiled(self, fns: tuple) -> tuple:
        """The blocks ``fns`` compiled as settings ``nlp.jit`` says (see below), in their order."""
        mode = jit_mode(self.settings["nlp"]["jit"])
        self.compiled_blocks = 0
        self._compiling: list = []  # shared objects of the blocks still interpreted ("background")
        if mode != "off":
            # Every block compiled, the constraints and objective (E, E0) as well: the backend
            # takes the NLP's derivatives from the blocks only (no_nlp_grad), never by
            # differentiating through E. In "background" mode the blocks not yet cached are
            # evaluated interpreted (and compiled for the next build).
            out = [compiled(f, self.settings, mode=mode) for f in fns]
            self.compiled_blocks = sum(o is not None for o in out)
            if mode in ("background", "cached"):
                self._compiling = [compiled_path(f, self.settings) for o, f in zip(out, fns) if o is None]
            fns = tuple(o if o is not None else f for o, f in zip(out, fns))
        self.interpreted_blocks = len(fns) - self.compiled_blocks  # evaluated interpreted (all, with "off")
        return fns


    def _floating_element_functions(self, p: Params, hs: bool, d: int, own_path: list[int], fs: FloatingShape):
        """:meth:`_element_functions` of a floating base (module docstring), and the release
        blocks: element variables z (scaled) = (T, the momentum copy H (3), x (15) and a at its
        d + 1 points, its knot torques, the locked legs' reactions at its d + 1 points), one more
        input, the base's parameters (BASE_PARAMETERS,), then with failed drives their ``drives``;
        the start's z0 = (x, a, tau, H, the reactions); a release's zr = (x at the release knot, H
        before, H after), its rows (H after - the momentum of what stays, :func:`release_function`)
        / scale. The drives' torque (:meth:`_torque_at`) enters the two-body residual as it enters
        the fixed-base one, and a locked leg's rows are the same relative kinematics."""
        L = self.layout
        s = L.scales
        nx, k = L.nx, L.n_lock
        zT, zH = ca.SX.sym("T"), ca.SX.sym("H", L.nh)
        zX, zA, zU = ca.SX.sym("X", nx, d + 1), ca.SX.sym("A", 6, d + 1), ca.SX.sym("U", 6, 2)
        zR = ca.SX.sym("R", k, d + 1)
        z = ca.vertcat(zT, zH, ca.vec(zX), ca.vec(zA), ca.vec(zU), *([ca.vec(zR)] if k else []))
        frac, pl, wts = ca.SX.sym("frac"), ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("weights", 2)
        bp = ca.SX.sym("base", BASE_PARAMETERS)
        drives = ca.SX.sym("drives", self.n_fault) if self.n_fault else None
        extra, extra_names = ([bp, drives], ["base", "drives"]) if self.n_fault else ([bp], ["base"])
        X = ca.diag(ca.DM(s.x)) @ zX
        A = ca.diag(ca.DM(s.a)) @ zA
        Uc = ca.diag(ca.DM(s.u)) @ zU
        Hm = ca.DM(s.h) * zH
        U = ca.horzcat(*[Uc[:, 0] + float(tj) * (Uc[:, 1] - Uc[:, 0]) for tj in L.taus])
        h = zT * s.horizon * frac
        fpt = floating_point_function(p, self.settings, fs.limits)
        pts = [fpt(X[:, j], A[:, j], self._torque_at(p, X[:, j], U[:, j], zR[:, j], drives), pl, Hm, bp)
               for j in range(d + 1)]  # each point's outputs once
        defects = self._defects(X, ca.horzcat(*[pt[0] for pt in pts]), h, hs)
        ivl = lim_.interval_expression(p, {"u0": Uc[:, 0], "u1": Uc[:, 1], "h": h})
        c = self._merged(ca.vertcat(defects, *[pts[j][1] for j in range(1, d + 1)], *[pts[j][2] for j in own_path],
                                    ivl, *self._lock_rows(p, X, range(1, d + 1), drives)))
        E, JE, HE, GE = self._element_blocks(z, c, U, h, [z, frac, pl, wts, *extra],
                                             ["z", "frac", "payload", "weights", *extra_names])
        x0, a0, u0, h0 = ca.SX.sym("x", nx), ca.SX.sym("a", 6), ca.SX.sym("u", 6), ca.SX.sym("H", L.nh)
        r0 = ca.SX.sym("r", k)
        z0 = ca.vertcat(x0, a0, u0, h0, *([r0] if k else []))
        X0 = ca.DM(s.x) * x0
        pt0 = fpt(X0, ca.DM(s.a) * a0, self._torque_at(p, X0, ca.DM(s.u) * u0, r0, drives), pl, ca.DM(s.h) * h0, bp)
        E0, JE0, HE0 = _point_blocks("start", z0, self._merged(ca.vertcat(pt0[1], pt0[2])), [pl, *extra],
                                     ["payload", *extra_names])
        xr, hb, ha = ca.SX.sym("x", nx), ca.SX.sym("H", L.nh), ca.SX.sym("H_after", L.nh)
        pl1 = ca.SX.sym("payload_after", PAYLOAD_SIZE)
        after = release_function(p)(ca.DM(s.x) * xr, ca.DM(s.h) * hb, pl, pl1, bp)
        RL, JRL, HRL = _point_blocks("release", ca.vertcat(xr, hb, ha), (ca.DM(s.h) * ha - after) / ca.DM(s.h),
                                     [pl, pl1, bp], ["payload", "payload_after", "base"])
        return self._compiled((E, JE, HE, E0, JE0, HE0, GE, RL, JRL, HRL))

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
        Xl = np.full((Np, L.nx), -inf)
        Xu = np.full((Np, L.nx), inf)
        Xl[0, :12] = Xu[0, :12] = problem.x0
        Al = np.full((Np, 6), -inf)
        Au = np.full((Np, 6), inf)
        for k, e in enumerate(L.phase_end_points()):
            ph = problem.phases[k]
            Xl[e, :6], Xu[e, :6] = ph.end_lb, ph.end_ub
            Xl[e, 6:12] = 0.0 if ph.end_velocity_lb is None else ph.end_velocity_lb
            Xu[e, 6:12] = 0.0 if ph.end_velocity_ub is None else ph.end_velocity_ub
            # At rest an equilibrium; at a release the push has faded out (one twist rate there
            # serves the phases on either side: the payload's dynamics are then the same).
            Al[e], Au[e] = 0.0, 0.0
        # Keep the Euler angles inside the chart (pitch away from +-pi/2).
        pb = self.settings["nlp"]["pitch_bound"]
        Xl[:, 4] = np.maximum(Xl[:, 4], -pb)
        Xu[:, 4] = np.minimum(Xu[:, 4], pb)
        fl = self._floating_bounds(problem, frac, Xl, Xu, lbx, ubx) if L.floating else None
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
        u0 = np.zeros(6) if tau0 is None else tau0
        if problem.faults:  # what the drives give at the start (a locked leg's reaction unknown: 0)
            u0 = (np.where(problem.faults.commanded, u0, 0.0)
                  - problem.faults.damping(p) * drive_rates(p, problem.start_pose, problem.start_velocity))
        if fl is None:
            g0 = np.array(self._start_path(problem.x0, u0, pl0)).ravel()
        else:  # the active vehicle's limits follow the mechanism's
            (btl, btu), (bhl, bhu) = fl["path"]
            lt, ut, lh, uh = (np.concatenate(ab) for ab in ((lt, btl), (ut, btu), (lh, bhl), (uh, bhu)))
            g0 = np.array(self._start_path(np.concatenate([problem.x0, np.zeros(3)]), u0, pl0,
                                           fl["momentum"], fl["parameters"])).ravel()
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
        mesh fractions, objective weights (and a floating base's :func:`base_parameters`), then
        with failed drives the drives' (:meth:`drive_parameters`)."""
        pl = np.asarray(problem.payload, float)
        per_phase = [pl if ph.payload else np.zeros_like(pl) for ph in problem.phases]
        if bool(problem.faults) != self.shape.drives:
            raise ValueError(f"an NLP built {'with' if self.shape.drives else 'without'} failed drives cannot plan "
                             f"{problem.faults.describe() or 'six healthy drives'}")
        extra = [base_parameters(problem)] if self.layout.floating else []
        if self.n_fault:
            extra.append(self.drive_parameters(problem))
        return np.concatenate([*per_phase, frac, [problem.weight_torque, problem.weight_time], *extra])

    def start_momentum(self, problem: Problem) -> np.ndarray:
        """A floating base: the stack's momentum at t = 0, (P, H) in I = B [N s, N m s], (6,): of
        the base (its twist ``base.velocity``) with the ring and the first phase's payload at the
        start state. H, about the stack's centre of mass, is the copies' value until a release."""
        pl = np.asarray(problem.payload, float) if problem.phases[0].payload else np.zeros(PAYLOAD_SIZE)
        return np.array(self._stack_momentum(problem.start_pose, problem.start_velocity, problem.base.twist, pl,
                                             problem.base.vector())).ravel()

    @functools.cached_property
    def _stack_momentum(self) -> ca.Function:
        q, w, nu = ca.SX.sym("q", 6), ca.SX.sym("w", 6), ca.SX.sym("nu", 6)
        pl, b = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("base", BASE_SIZE)
        return ca.Function("stack_momentum", [q, w, nu, pl, b], [tb.stack_momentum(self.params, q, w, nu, pl, b)])

    def momentum_after(self, problem: Problem, x: np.ndarray, momentum: np.ndarray, k: int) -> np.ndarray:
        """A floating base: the angular momentum in I [N m s] (3,) of what stays after the
        release that starts phase k, at the release state x (15,) with the momentum before it."""
        pv = self.parameters(problem, np.zeros(self.layout.n_int))
        pl = pv[:PAYLOAD_SIZE * len(problem.phases)].reshape(len(problem.phases), PAYLOAD_SIZE)
        return np.array(self._momentum_after(x, momentum, pl[k - 1], pl[k], base_parameters(problem))).ravel()

    def _floating_bounds(self, problem: Problem, frac: np.ndarray, Xl: np.ndarray, Xu: np.ndarray,
                         lbx: np.ndarray, ubx: np.ndarray) -> dict:
        """A floating base's part of :meth:`bounds`: B's attitude zero at t = 0 (I is B then), its
        pitch within the chart, the momentum copies fixed to the start's momentum outside the
        phases after a release (set in Xl, Xu, lbx, ubx); returns what the path bounds need:
        {"path": ((tight lb, ub), (hard lb, ub)) of the base limits, "momentum": H (3,) [N m s],
        "parameters": the base's NLP parameters}."""
        L = self.layout
        pb = self.settings["nlp"]["pitch_bound"]
        Xl[0, 12:], Xu[0, 12:] = 0.0, 0.0
        Xl[:, 13] = np.maximum(Xl[:, 13], -pb)
        Xu[:, 13] = np.minimum(Xu[:, 13], pb)
        H0 = self.start_momentum(problem)[3:6]
        known = ~np.isin(L.phase_of_interval, L.released)
        lbx[L.h_index[known]] = ubx[L.h_index[known]] = H0 / L.scales.h
        names = self.shape.base.limits
        ms = self.settings["margins"]
        return {"path": (lim_.base_path_bounds(problem.base, names, ms), lim_.base_path_bounds(problem.base, names, None)),
                "momentum": H0, "parameters": base_parameters(problem)}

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
        rates = np.array(self._rates.map(L.n_points)(X[:, 0:12].T)).T
        out = U - F.damping(problem.params)[None, :] * rates
        if L.n_lock:
            out[:, F.locked] += L.reactions(v)
        return out

    def pack(self, problem: Problem, T, X, A, U, H=None) -> np.ndarray:
        """A scaled decision vector (nv,) from horizons T (P,), states X (Np, nx), twist rates A
        (Np, 6), the torque each drive gives at every point U (Np, 6) [N m] (e.g. a plan's) and,
        with a floating base, the momentum copies H (Ni, 3) [N m s]: the knot torques of the
        drives that give a command, the locked legs' reactions."""
        L = self.layout
        F = problem.faults
        Uk = L.knot_controls(U)
        if F:
            Uk = np.where(F.commanded, Uk, 0.0)
        return L.pack(T, X, A, Uk, H, np.asarray(U)[:, F.locked] if L.n_lock else None)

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
