"""NLP solver backends: a built NLP in, one of four outcomes out.

A backend owns everything solver-specific: its name, its options (the settings section named
after it), the translation of its status words into :class:`Outcome` (solved / infeasible /
timeout / failed) and how a wall-clock deadline stops it. The planner sees only the outcome
(and reports the backend's own status word as is). ``solver.backend`` in planner/settings.toml
chooses one from :data:`BACKENDS`; Ipopt is the first.

To add a backend: a class with ``name`` and ``build(nlp, derivatives, options) -> callable``
whose call returns a :class:`BackendResult`, registered in :data:`BACKENDS`, and its options
section in the settings.
"""
from __future__ import annotations

import dataclasses
import enum
import math
import time
from typing import Any, Callable, Mapping

import casadi as ca
import numpy as np

__all__ = ["Outcome", "BackendResult", "IpoptBackend", "BACKENDS", "backend"]


class Outcome(enum.Enum):
    """What a solve came to, whatever the backend."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    TIMEOUT = "timeout"
    FAILED = "failed"


@dataclasses.dataclass(frozen=True)
class BackendResult:
    """A backend's answer: the outcome, its own status word, the last iterate (scaled, (nv,)),
    constraint values (ng,), objective, bound and constraint multipliers, iterations, wall time [s]."""

    outcome: Outcome
    status: str
    x: np.ndarray
    g: np.ndarray
    f: float
    lam_x: np.ndarray
    lam_g: np.ndarray
    iterations: int
    solve_time: float


class _Deadline(ca.Callback):
    """Ipopt iteration callback that stops the solve past a wall-clock deadline (time.monotonic)."""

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


class IpoptBackend:
    """Ipopt through CasADi's nlpsol, with the NLP's own exact derivatives."""

    name = "ipopt"
    # Ipopt's return statuses that prove no feasible point nearby (restoration failed included:
    # it means the constraints could not be satisfied from the last iterate).
    INFEASIBLE = frozenset(("Infeasible_Problem_Detected", "Restoration_Failed", "Local_Infeasibility"))
    TIMEOUT = frozenset(("User_Requested_Stop",))  # the deadline callback stopped it
    # The fast path's options (settings [ipopt]): MUMPS without its own scaling and permutation,
    # AMD ordering, a start kept 1e-6 inside the bounds. Where a solve with them fails (or a
    # warm-started one ends infeasible), the same problem is solved again with Ipopt's own
    # defaults for these from the same start without multipliers: that answer is the verdict.
    FAST_OPTIONS = frozenset(("mumps_permuting_scaling", "mumps_scaling", "mumps_pivot_order",
                              "warm_start_init_point", "warm_start_bound_push", "warm_start_bound_frac",
                              "warm_start_slack_bound_push", "warm_start_slack_bound_frac",
                              "warm_start_mult_bound_push"))

    def build(self, nlp: Mapping[str, ca.MX], derivatives: Mapping[str, ca.Function],
              options: Mapping[str, Any]) -> Callable[..., BackendResult]:
        """The solve function of an NLP {x, p, f, g} with derivatives grad_f, jac_g, hess_lag."""
        opts_ipopt = dict(options)
        if "print_level" in opts_ipopt:
            opts_ipopt["print_level"] = int(opts_ipopt["print_level"])
        cb = _Deadline()
        opts = {"print_time": False, "hess_lag": derivatives["hess_lag"],
                "jac_g": derivatives["jac_g"], "grad_f": derivatives["grad_f"],
                "calc_lam_p": False, "no_nlp_grad": True,
                "iteration_callback": cb, "iteration_callback_ignore_errors": False}
        # The derivatives are the NLP's own (possibly compiled) blocks: CasADi is told not to
        # build its own gradient of the Lagrangian (no_nlp_grad; it would differentiate through
        # compiled code, which it cannot) and not to compute the parameters' multipliers
        # (calc_lam_p), which nothing reads: a one-iteration re-solve 24.5 -> 13.4 ms CPU.
        solver = ca.nlpsol("collocation", "ipopt", dict(nlp), dict(opts, ipopt=opts_ipopt))
        plain_ipopt = {k: v for k, v in opts_ipopt.items() if k not in self.FAST_OPTIONS}
        fallback: list[Any] = []  # the solver with Ipopt's own options, built on first need

        def run(sv, args) -> tuple[Outcome, str, dict[str, Any], dict[str, Any], float]:
            t0 = time.perf_counter()
            sol = sv(**args)
            dt = time.perf_counter() - t0
            st = sv.stats()
            status = str(st.get("return_status", "unknown"))
            if st.get("success", False):
                outcome = Outcome.SOLVED
            elif status in self.TIMEOUT:
                outcome = Outcome.TIMEOUT
            elif status in self.INFEASIBLE:
                outcome = Outcome.INFEASIBLE
            else:
                outcome = Outcome.FAILED
            return outcome, status, sol, st, dt

        def solve(*, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None, deadline: float = math.inf
                  ) -> BackendResult:
            cb.deadline = deadline
            args = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            warm = lam_x0 is not None and lam_g0 is not None
            outcome, status, sol, st, dt = run(solver, dict(args, lam_x0=lam_x0, lam_g0=lam_g0) if warm else args)
            iters = int(st.get("iter_count", 0))
            retry = outcome is Outcome.FAILED or (outcome is Outcome.INFEASIBLE and warm)
            if retry and plain_ipopt != opts_ipopt and time.monotonic() < deadline:
                if not fallback:
                    fallback.append(ca.nlpsol("collocation_plain", "ipopt", dict(nlp), dict(opts, ipopt=plain_ipopt)))
                outcome, status, sol, st, dt2 = run(fallback[0], args)
                iters += int(st.get("iter_count", 0))
                dt += dt2
            return BackendResult(outcome, status, np.array(sol["x"]).ravel(), np.array(sol["g"]).ravel(),
                                 float(sol["f"]), np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel(),
                                 iters, dt)

        solve.solver = solver  # type: ignore[attr-defined]
        return solve


BACKENDS = {IpoptBackend.name: IpoptBackend}


def backend(name: str):
    """The backend registered as ``name``."""
    try:
        return BACKENDS[name]()
    except KeyError:
        raise ValueError(f"unknown solver backend {name!r} (known: {', '.join(BACKENDS)})") from None
