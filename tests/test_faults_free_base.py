"""A failed drive while two comparable vehicles dock: faults on a floating base, against the
numpy references (tests/reference.py for the kinematics, tests/reference_two_body.py for the
three free bodies), independent of casadi and models/.

The case: the IDSS-corner capture of the 12 t vehicle by the 26 t active vehicle of
tests/test_free_base.py, leg 2 failed. The drive's law is exact in the plan (a free drive's
torque is zero as a number; a shorted drive's is -drive_damping alpha_dot, alpha_dot from the
reference kinematics: to round-off, 1e-12 of its peak); the stack's momentum is what the NLP
eliminates the base's twist by, so it is constant to round-off (1e-11 of the momentum the legs
exchange, as tests/test_free_base.py); a weak drive keeps its scaled limit to the solver's
constraint tolerance (1e-6 of tau_max: Ipopt's constr_viol_tol in the scaled NLP).
"""
from __future__ import annotations

import numpy as np
import pytest

import reference as ref
import reference_two_body as rt
from planner import InvalidRequest, parse
from test_free_base import BASE, ROUND_OFF, body, corner, states

LEG = 2
INTERVALS = 20  # the claims are about the law and the momentum at every point, not the mesh


def floating(fault: dict) -> dict:
    return dict(corner(12000.0), base=BASE, faults=[fault], grid={"intervals": INTERVALS})


@pytest.fixture(scope="module", params=["weak", "free", "shorted"])
def solved(request, planner):
    fault = {"leg": LEG, "mode": request.param, **({"torque_scale": 0.5} if request.param == "weak" else {})}
    r = parse(floating(fault))
    plan = planner.solve(r.problem, r.transcription)
    assert plan.status == "solved", plan.reason
    return request.param, r.problem, plan


@pytest.mark.slow
def test_a_faulted_floating_capture_is_verified_on_both_bodies(solved):
    mode, problem, plan = solved
    v = plan.verification
    assert v.passed and v.base_error is not None
    # free and shorted drives leave a direction no command holds: verified segment by segment
    assert v.mode == ("open-loop" if mode == "weak" else "segments")


@pytest.mark.slow
def test_the_stack_keeps_its_momentum_with_a_failed_drive(solved, mech):
    _, problem, plan = solved
    b, pl = problem.base, ref.payload_from_vector(problem.payload)
    PH = np.array([np.concatenate(rt.momentum(mech, body(b), pl, states(plan, k))) for k in range(len(plan.t))])
    exchanged = b.mass * np.abs(plan.base_velocity[:, 0:3] - plan.base_velocity[0, 0:3]).max()
    assert exchanged > 100.0  # N s: the base did give way
    assert np.abs(PH - PH[0]).max() <= ROUND_OFF * exchanged


@pytest.mark.slow
def test_the_failed_drive_gives_what_its_mode_says(solved, mech):
    mode, problem, plan = solved
    p = problem.params
    tau = plan.tau[:, LEG - 1]
    if mode == "free":
        assert np.all(tau == 0.0)
    elif mode == "shorted":
        law = np.array([-p.drive_damping * ref.input_rates(mech, x[0:6], x[6:12])[LEG - 1] for x in plan.x])
        assert np.max(np.abs(law)) > 1.0  # N m: the leg runs at tens of rad/s at latching
        assert np.max(np.abs(tau - law)) <= 1e-12 * np.max(np.abs(law))
    else:
        assert np.max(np.abs(tau)) <= 0.5 * p.tau_max * (1 + 1e-6)


def test_a_locked_leg_that_the_floating_start_moves_is_refused_naming_it():
    with pytest.raises(InvalidRequest) as exc:
        parse(floating({"leg": LEG, "mode": "locked"}))
    assert exc.value.field == "start.velocity" and f"leg {LEG} is locked, but the start moves it" in exc.value.message
