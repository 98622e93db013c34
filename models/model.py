"""The model object: named CasADi Functions built once from the parameters, with numeric wrappers.

Functions (SX inside, callable with SX, MX or numbers), inputs in this order:

=====================  =========================================  ==============================
name                   inputs                                     outputs
=====================  =========================================  ==============================
inverse_kinematics     q                                          alpha, leg_length, leg_direction
                                                                  (3x6), base_angle, ring_angle
input_rates            q, w                                       alpha_dot
input_accelerations    q, w, wdot                                 alpha_ddot
jacobian               q                                          K (w = K alpha_dot)
leg_matrix             q                                          A (Ldot = A w)
mass_matrix            q, payload                                 M
coriolis               q, alpha_dot, payload                      h = C alpha_dot
coriolis_paper         q, alpha_dot, payload                      the literal (3.14) terms
kinetic_energy         q, w, payload                              T
inverse_dynamics       q, alpha_dot, alpha_ddot, wrench, payload  tau (Lagrange-Euler, exact)
inverse_dynamics_paper q, alpha_dot, alpha_ddot, wrench, payload  tau (literal (3.14), (3.13))
forward_dynamics       q, alpha_dot, tau, wrench, payload         alpha_ddot
inverse_dynamics_pose  q, w, wdot, wrench, payload                tau (Newton-Euler)
forward_dynamics_pose  q, w, tau, wrench, payload                 wdot
generalized_load       q, wrench                                  Q = K^T W
generalized_load_paper q, wrench                                  literal (3.13)
interface_load         q, w, wdot, payload                        force_R, moment_R
singularity            q                                          det_ratio
forward_kinematics     alpha, guess                               q (Newton rootfinder, MX)
=====================  =========================================  ==============================

With a floating base (models/two_body.py, models/MODEL.md "A floating base"; no gravity), in
``Model.two_body_functions``, built on first use (``model[name]`` finds either table):

==============================  ==========================================  ==============================
name                            inputs                                      outputs
==============================  ==========================================  ==============================
two_body_residual               q, w, wdot, nu, nu_dot, tau, payload, base  residual (12: ring, base)
two_body_forward_dynamics       q, w, nu, tau, payload, base                wdot, nu_dot
base_acceleration               q, w, wdot, nu, tau, base                   nu_dot (base Newton-Euler)
absolute_twist                  q, w, nu                                    w_abs
absolute_twist_rate             q, w, wdot, nu, nu_dot                      wdot_abs
stack_centre_of_mass            q, payload, base                            com
stack_momentum                  q, w, nu, payload, base                     momentum (P, H about com)
stack_kinetic_energy            q, w, nu, payload, base                     T
base_twist_from_momentum        q, w, momentum, payload, base               nu
momentum_rate_in_base           momentum, nu                                momentum_dot
momentum_form                   q, w, wdot, momentum, tau, payload, base    residual (6: ring), nu, nu_dot
momentum_form_forward_dynamics  q, w, momentum, tau, payload, base          wdot, nu, nu_dot
interface_load_absolute         q, w, wdot, nu, nu_dot, payload             force_R, moment_R
base_pose_rate                  base_pose, nu                               base_pose_dot
==============================  ==========================================  ==============================

q is the pose, w = (v, omega) and wdot = (dv/dt, domega/dt) in B; wrench = (F, M_c) in B,
applied by the target to the ring; payload the 10-vector of :mod:`models.dynamics`. Where a
function's configuration is q, the alpha-side value is q = FK(alpha) (see :meth:`Model.fk`).
With a base, q, w and wdot stay relative to B; nu = (V_B, Omega) is B's twist and nu_dot the
rate of its B components; base the 10-vector of :meth:`models.base.Base.vector`; momentum the
stack's (P [N s], H [N m s] about its centre of mass) and base_pose B's (position, angles) in I.
"""
from __future__ import annotations

import functools
import logging

import casadi as ca
import numpy as np

from . import dynamics as dyn
from . import kinematics as kin
from . import two_body as tb
from .base import BASE_SIZE
from .params import Params, default
from .payload import payload_from_request  # re-exported: it moved to the CasADi-free models.payload

__all__ = ["Model", "KinematicsError", "payload_from_request"]

log = logging.getLogger(__name__)

# Newton forward kinematics: residual tolerance on leg lengths [m] and iteration cap. The
# tolerance is round-off level for metre-scale legs; 50 iterations are far more than the
# quadratic convergence needs from any pose continuous with the guess.
_FK_TOL_M = 1e-12
_FK_MAX_ITER = 50


# The floating base's Functions (Model.two_body_functions), by name.
_TWO_BODY_NAMES = frozenset({
    "two_body_residual", "two_body_forward_dynamics", "base_acceleration", "absolute_twist",
    "absolute_twist_rate", "stack_centre_of_mass", "stack_momentum", "stack_kinetic_energy",
    "base_twist_from_momentum", "momentum_rate_in_base", "momentum_form",
    "momentum_form_forward_dynamics", "interface_load_absolute", "base_pose_rate",
})


class KinematicsError(ValueError):
    """Forward kinematics did not converge (the angles are unreachable from the guess)."""


class Model:
    """The mechanism with a given parameter set and (default) payload.

    Parameters
    ----------
    params : Params, optional
        Defaults to models/default.toml.
    payload : array (10,), optional
        Default payload for the numeric wrappers (see :func:`models.dynamics.payload_vector`).
    """

    def __init__(self, params: Params | None = None, payload: np.ndarray | None = None):
        self.params = params if params is not None else default()
        self.payload = np.zeros(dyn.PAYLOAD_SIZE) if payload is None else np.asarray(payload, float)

    # -- symbolic functions -------------------------------------------------------------
    @functools.cached_property
    def functions(self) -> dict[str, ca.Function]:
        """All named Functions (see the module docstring), built once."""
        p = self.params
        q, w, wd = ca.SX.sym("q", 6), ca.SX.sym("w", 6), ca.SX.sym("wdot", 6)
        ad, add, tau = ca.SX.sym("alpha_dot", 6), ca.SX.sym("alpha_ddot", 6), ca.SX.sym("tau", 6)
        W, pl = ca.SX.sym("wrench", 6), ca.SX.sym("payload", dyn.PAYLOAD_SIZE)
        F = {}

        def fn(name, ins, outs, in_names, out_names):
            F[name] = ca.Function(name, ins, outs, in_names, out_names)

        base_c, ring_c = kin.cone_cosines(p, q)
        fn("inverse_kinematics", [q],
           [kin.input_angles(p, q), kin.leg_lengths(p, q), kin.leg_directions(p, q),
            ca.acos(base_c), ca.acos(ring_c)],
           ["q"], ["alpha", "leg_length", "leg_direction", "base_angle", "ring_angle"])
        fn("input_rates", [q, w], [kin.input_rates(p, q, w)], ["q", "w"], ["alpha_dot"])
        fn("input_accelerations", [q, w, wd], [kin.leg_accelerations(p, q, w, wd) / p.lam],
           ["q", "w", "wdot"], ["alpha_ddot"])
        fn("leg_matrix", [q], [kin.leg_matrix(p, q)], ["q"], ["A"])
        K = dyn.jacobian(p, q)
        fn("jacobian", [q], [K], ["q"], ["K"])
        M = dyn.mass_matrix(p, q, pl)
        fn("mass_matrix", [q, pl], [M], ["q", "payload"], ["M"])
        h = dyn.coriolis(p, q, ad, pl)
        fn("coriolis", [q, ad, pl], [h], ["q", "alpha_dot", "payload"], ["h"])
        h_paper = dyn.coriolis_paper(p, q, ad, pl)
        fn("coriolis_paper", [q, ad, pl], [h_paper], ["q", "alpha_dot", "payload"], ["h"])
        fn("kinetic_energy", [q, w, pl], [dyn.kinetic_energy(p, q, w, pl)], ["q", "w", "payload"], ["T"])
        Wg = dyn.gravity_wrench(p, q, pl)
        Q = dyn.generalized_load(p, q, W + Wg)
        Q_paper = dyn.generalized_load_paper(p, q, W + Wg)
        fn("inverse_dynamics", [q, ad, add, W, pl], [ca.mtimes(M, add) + h - Q],
           ["q", "alpha_dot", "alpha_ddot", "wrench", "payload"], ["tau"])
        fn("inverse_dynamics_paper", [q, ad, add, W, pl], [ca.mtimes(M, add) + h_paper - Q_paper],
           ["q", "alpha_dot", "alpha_ddot", "wrench", "payload"], ["tau"])
        fn("forward_dynamics", [q, ad, tau, W, pl], [ca.solve(M, tau + Q - h)],
           ["q", "alpha_dot", "tau", "wrench", "payload"], ["alpha_ddot"])
        fn("forward_dynamics_paper", [q, ad, tau, W, pl], [ca.solve(M, tau + Q_paper - h_paper)],
           ["q", "alpha_dot", "tau", "wrench", "payload"], ["alpha_ddot"])
        fn("inverse_dynamics_pose", [q, w, wd, W, pl], [dyn.inverse_dynamics_pose(p, q, w, wd, W, pl)],
           ["q", "w", "wdot", "wrench", "payload"], ["tau"])
        fn("forward_dynamics_pose", [q, w, tau, W, pl], [dyn.forward_dynamics_pose(p, q, w, tau, W, pl)],
           ["q", "w", "tau", "wrench", "payload"], ["wdot"])
        fn("dynamics_residual", [q, w, wd, tau, W, pl], [dyn.dynamics_residual(p, q, w, wd, tau, W, pl)],
           ["q", "w", "wdot", "tau", "wrench", "payload"], ["residual"])
        fn("generalized_load", [q, W], [dyn.generalized_load(p, q, W)], ["q", "wrench"], ["Q"])
        fn("generalized_load_paper", [q, W], [dyn.generalized_load_paper(p, q, W)], ["q", "wrench"], ["Q"])
        il = dyn.interface_load(p, q, w, wd, pl)
        fn("interface_load", [q, w, wd, pl], [il[0:3], il[3:6]], ["q", "w", "wdot", "payload"],
           ["force_R", "moment_R"])
        fn("singularity", [q], [dyn.singularity_measure(p, q)], ["q"], ["det_ratio"])
        fn("pose_rate", [q, w], [kin.pose_rate(q, w)], ["q", "w"], ["q_dot"])
        # Forward kinematics as a rootfinder (for symbolic alpha-side use; numeric use: fk()).
        alpha = ca.SX.sym("alpha", 6)
        res = ca.Function("fk_residual", [q, alpha], [(kin.input_angles(p, q) - alpha) * p.lam])
        F["forward_kinematics_rootfinder"] = ca.rootfinder(
            "forward_kinematics", "newton", res, {"abstol": _FK_TOL_M, "max_iter": _FK_MAX_ITER,
                                                   "error_on_fail": True})
        return F

    @functools.cached_property
    def two_body_functions(self) -> dict[str, ca.Function]:
        """The floating base's Functions (second table of the module docstring), built on first
        use (about 0.2 s, which a model without a base does not pay)."""
        F = {}

        def fn(name, ins, outs, in_names, out_names):
            F[name] = ca.Function(name, ins, outs, in_names, out_names)

        p = self.params
        q, w, wd = ca.SX.sym("q", 6), ca.SX.sym("w", 6), ca.SX.sym("wdot", 6)
        tau, pl = ca.SX.sym("tau", 6), ca.SX.sym("payload", dyn.PAYLOAD_SIZE)
        nu, nud = ca.SX.sym("nu", 6), ca.SX.sym("nu_dot", 6)
        b, h, bp = ca.SX.sym("base", BASE_SIZE), ca.SX.sym("momentum", 6), ca.SX.sym("base_pose", 6)
        fn("two_body_residual", [q, w, wd, nu, nud, tau, pl, b],
           [tb.two_body_residual(p, q, w, wd, nu, nud, tau, pl, b)],
           ["q", "w", "wdot", "nu", "nu_dot", "tau", "payload", "base"], ["residual"])
        fn("two_body_forward_dynamics", [q, w, nu, tau, pl, b],
           list(tb.two_body_forward_dynamics(p, q, w, nu, tau, pl, b)),
           ["q", "w", "nu", "tau", "payload", "base"], ["wdot", "nu_dot"])
        fn("base_acceleration", [q, w, wd, nu, tau, b], [tb.base_acceleration(p, q, w, wd, nu, tau, b)],
           ["q", "w", "wdot", "nu", "tau", "base"], ["nu_dot"])
        fn("absolute_twist", [q, w, nu], [tb.absolute_twist(q, w, nu)], ["q", "w", "nu"], ["w_abs"])
        fn("absolute_twist_rate", [q, w, wd, nu, nud], [tb.absolute_twist_rate(q, w, wd, nu, nud)],
           ["q", "w", "wdot", "nu", "nu_dot"], ["wdot_abs"])
        fn("stack_centre_of_mass", [q, pl, b], [tb.stack_centre_of_mass(p, q, pl, b)],
           ["q", "payload", "base"], ["com"])
        fn("stack_momentum", [q, w, nu, pl, b], [tb.stack_momentum(p, q, w, nu, pl, b)],
           ["q", "w", "nu", "payload", "base"], ["momentum"])
        fn("stack_kinetic_energy", [q, w, nu, pl, b], [tb.stack_kinetic_energy(p, q, w, nu, pl, b)],
           ["q", "w", "nu", "payload", "base"], ["T"])
        fn("base_twist_from_momentum", [q, w, h, pl, b], [tb.base_twist_from_momentum(p, q, w, h, pl, b)],
           ["q", "w", "momentum", "payload", "base"], ["nu"])
        fn("momentum_rate_in_base", [h, nu], [tb.momentum_rate_in_base(h, nu)], ["momentum", "nu"],
           ["momentum_dot"])
        fn("momentum_form", [q, w, wd, h, tau, pl, b], list(tb.momentum_form(p, q, w, wd, h, tau, pl, b)),
           ["q", "w", "wdot", "momentum", "tau", "payload", "base"], ["residual", "nu", "nu_dot"])
        fn("momentum_form_forward_dynamics", [q, w, h, tau, pl, b],
           list(tb.momentum_form_forward_dynamics(p, q, w, h, tau, pl, b)),
           ["q", "w", "momentum", "tau", "payload", "base"], ["wdot", "nu", "nu_dot"])
        il = tb.interface_load_absolute(p, q, w, wd, nu, nud, pl)
        fn("interface_load_absolute", [q, w, wd, nu, nud, pl], [il[0:3], il[3:6]],
           ["q", "w", "wdot", "nu", "nu_dot", "payload"], ["force_R", "moment_R"])
        fn("base_pose_rate", [bp, nu], [tb.base_pose_rate(bp, nu)], ["base_pose", "nu"], ["base_pose_dot"])
        return F

    def __getitem__(self, name: str) -> ca.Function:
        """The named Function of either table (the floating base's built on first use)."""
        if name in self.functions:
            return self.functions[name]
        if name in _TWO_BODY_NAMES:
            return self.two_body_functions[name]
        raise KeyError(f"no Function {name!r} (known: {', '.join(sorted([*self.functions, *_TWO_BODY_NAMES]))})")

    def in_alpha(self, name: str) -> ca.Function:
        """The Function ``name`` with its pose input q replaced by alpha through FK (MX)."""
        f = self[name]
        alpha = ca.MX.sym("alpha", 6)
        q = self.functions["forward_kinematics_rootfinder"](ca.DM(self.params.q_home), alpha)
        ins = [ca.MX.sym(f.name_in(i), f.size_in(i)) for i in range(1, f.n_in())]
        outs = f.call([q, *ins])
        return ca.Function(f"{name}_alpha", [alpha, *ins], outs, ["alpha", *f.name_in()[1:]], f.name_out())

    # -- numeric wrappers ---------------------------------------------------------------
    def _pl(self, payload) -> np.ndarray:
        return self.payload if payload is None else np.asarray(payload, float)

    def ik(self, q) -> dict[str, np.ndarray]:
        """Inverse kinematics at pose q (6,): alpha [rad], leg_length [m], leg_direction (6, 3),
        base_angle and ring_angle [rad] (Hooke joint angles from the x axes)."""
        out = self.functions["inverse_kinematics"](q=np.asarray(q, float))
        return {
            "alpha": _v(out["alpha"]), "leg_length": _v(out["leg_length"]),
            "leg_direction": np.array(out["leg_direction"]).T,
            "base_angle": _v(out["base_angle"]), "ring_angle": _v(out["ring_angle"]),
        }

    def fk(self, alpha, guess=None) -> np.ndarray:
        """Forward kinematics alpha (6,) [rad] -> q (6,), Newton from ``guess`` (default home).

        Raises :class:`KinematicsError` when Newton does not converge.
        """
        p = self.params
        target = np.asarray(alpha, float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise KinematicsError(f"alpha must be 6 finite numbers, got {alpha!r}")
        q = p.q_home.copy() if guess is None else np.array(guess, float)
        ik, A = self.functions["inverse_kinematics"], self.functions["leg_matrix"]
        res = np.inf
        for _ in range(_FK_MAX_ITER):
            r = (_v(ik(q)[0]) - target) * p.lam  # leg length residual [m]
            res = float(np.max(np.abs(r)))
            if res < _FK_TOL_M:
                return q
            # dL/dq = A P with P = blockdiag(1, E(angles)).
            J = np.array(A(q)) @ _block_p(q)
            try:
                dq = np.linalg.solve(J, r)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(dq)):
                break
            q = q - dq
        raise KinematicsError(f"forward kinematics did not converge for alpha={target.tolist()} "
                              f"(leg length residual {res:.3g} m after {_FK_MAX_ITER} Newton steps): "
                              f"the angles are outside the workspace reachable from the guess")

    def alpha_state(self, q, w, wdot=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha, alpha_dot, alpha_ddot) from the pose-space state (wdot defaults to zero)."""
        wdot = np.zeros(6) if wdot is None else np.asarray(wdot, float)
        a = _v(self.functions["inverse_kinematics"](q)[0])
        ad = _v(self.functions["input_rates"](q, w))
        add = _v(self.functions["input_accelerations"](q, w, wdot))
        return a, ad, add

    def pose_state(self, alpha, alpha_dot, alpha_ddot=None, guess=None):
        """(q, w, wdot) from the alpha-side state: FK, w = K alpha_dot, wdot from Lddot."""
        q = self.fk(alpha, guess)
        K = np.array(self.functions["jacobian"](q))
        w = K @ np.asarray(alpha_dot, float)
        add = np.zeros(6) if alpha_ddot is None else np.asarray(alpha_ddot, float)
        bias = _v(self.functions["input_accelerations"](q, w, np.zeros(6)))
        wdot = K @ (add - bias)
        return q, w, wdot

    def mass_matrix(self, q, payload=None) -> np.ndarray:
        """M (6, 6) [kg m^2] at pose q."""
        return np.array(self.functions["mass_matrix"](q, self._pl(payload)))

    def inverse_dynamics(self, alpha, alpha_dot, alpha_ddot, wrench=None, payload=None, guess=None) -> np.ndarray:
        """tau (6,) [N m] from the alpha-side state (toppra's ``inv_dyn(q, qd, qdd)`` signature
        with the defaults). The pose comes from FK started at ``guess`` (6,) (default home): a
        caller that walks along a path passes the previous pose (see planner.retime)."""
        q = self.fk(alpha, guess)
        W = np.zeros(6) if wrench is None else np.asarray(wrench, float)
        return _v(self.functions["inverse_dynamics"](q, alpha_dot, alpha_ddot, W, self._pl(payload)))

    def inverse_dynamics_pose(self, q, w, wdot, wrench=None, payload=None) -> np.ndarray:
        """tau (6,) [N m] from pose, twist (v, omega) and its rate, all in B (Newton-Euler)."""
        W = np.zeros(6) if wrench is None else np.asarray(wrench, float)
        return _v(self.functions["inverse_dynamics_pose"](q, w, wdot, W, self._pl(payload)))

    def kinetic_energy(self, q, w, payload=None) -> float:
        """T [J] at pose q with twist w."""
        return float(self.functions["kinetic_energy"](q, w, self._pl(payload)))

    def interface_loads(self, q, w, wdot, payload=None) -> dict[str, float]:
        """axial [N], lateral [N], bending [N m], torsion [N m] on the payload (R axes)."""
        F, M = self.functions["interface_load"](q, w, wdot, self._pl(payload))
        F, M = _v(F), _v(M)
        return {"axial": float(F[0]), "lateral": float(np.hypot(F[1], F[2])),
                "bending": float(np.hypot(M[1], M[2])), "torsion": float(M[0])}

    def conditioning(self, q) -> dict[str, float]:
        """Distance from singularity at q: det ratio, smallest singular value and condition of A."""
        A = np.array(self.functions["leg_matrix"](q))
        s = np.linalg.svd(A, compute_uv=False)
        return {"det_ratio": float(self.functions["singularity"](q)), "sigma_min": float(s[-1]),
                "condition": float(s[0] / s[-1])}


def _v(x) -> np.ndarray:
    return np.array(x, dtype=float).reshape(-1)


def _block_p(q) -> np.ndarray:
    """P(q) = blockdiag(1, E(angles)), so that w = P dq/dt, shape (6, 6)."""
    th, ph = q[4], q[5]
    E = np.array([[np.cos(th) * np.cos(ph), -np.sin(ph), 0.0],
                  [np.cos(th) * np.sin(ph), np.cos(ph), 0.0],
                  [-np.sin(th), 0.0, 1.0]])
    P = np.eye(6)
    P[3:, 3:] = E
    return P
