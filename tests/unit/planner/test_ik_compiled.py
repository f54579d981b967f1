"""The compiled IK (services.planner.ik_compiled) against pinocchio and against the same IK run in Python."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from proto import IkMode
from services.planner import ik, ik_compiled
from services.planner.kinematics import RobotKinematics, SerialChain


@pytest.fixture(scope="module", params=("baxter", "yumi"))
def kin(request) -> RobotKinematics:
    return RobotKinematics.load(request.param)


@pytest.mark.parametrize("side", ("left", "right"))
def test_the_chain_gives_pinocchios_pose_and_jacobian(kin, side):
    arm = kin.arm(side)
    assert arm.chain is not None, arm.chain_error
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = arm.random_configuration(rng)
        p, r, jac = ik_compiled.fk_jacobian(arm.chain, q)
        p_ref, r_ref, jac_ref = arm.fk_jacobian(q)
        np.testing.assert_allclose(p, p_ref, atol=1e-12)
        np.testing.assert_allclose(r, r_ref, atol=1e-12)
        np.testing.assert_allclose(jac, jac_ref, atol=1e-12)


def test_log3_matches_pinocchio_from_zero_to_pi():
    rng = np.random.default_rng(2)
    out = np.empty(3)
    angles = np.concatenate([[0.0, 1e-9, 1e-5, 1e-3], rng.uniform(0, np.pi, 300), np.pi - np.geomspace(1e-2, 1e-8, 30)])
    for angle in angles:
        axis = rng.normal(size=3)
        w = axis / np.linalg.norm(axis) * angle
        r = pin.exp3(w)
        got_angle = ik_compiled.log3(r, out)
        assert got_angle == pytest.approx(angle, abs=1e-6)
        # Near pi, w and -w are the same rotation: compare rotations, and the vector where it is unique.
        np.testing.assert_allclose(pin.exp3(out), r, atol=1e-7)
        if angle < np.pi - 1e-3:
            np.testing.assert_allclose(out, pin.log3(r), atol=1e-9)


@pytest.mark.parametrize("mode", list(IkMode))
def test_compiled_and_python_take_the_same_steps(kin, mode):
    """The same targets, seeds and restarts: the same attempts, iterations and answer, to rounding."""
    arm = kin.arm("left")
    for i in range(40):
        rng = np.random.default_rng(100 + i)
        target = ik.IkTarget(arm.fk(arm.random_configuration(rng)), mode)
        start = arm.random_configuration(rng)
        fast = ik.solve(arm, target, start, rng=np.random.default_rng(i))
        slow = ik.solve(arm, target, start, rng=np.random.default_rng(i), compiled=False)
        assert (fast.success, fast.attempts, fast.iterations) == (slow.success, slow.attempts, slow.iterations)
        np.testing.assert_allclose(fast.q_rad, slow.q_rad, atol=1e-9)
        assert fast.position_error_m == pytest.approx(slow.position_error_m, abs=1e-12)
        assert fast.orientation_error_rad == pytest.approx(slow.orientation_error_rad, abs=1e-9)


def test_a_refused_solution_resumes_with_the_next_attempt(kin):
    arm = kin.arm("right")
    rng = np.random.default_rng(4)
    target = ik.IkTarget(arm.fk(arm.random_configuration(rng)))
    start = arm.random_configuration(rng)
    refused: list[np.ndarray] = []

    def refuse_twice(q: np.ndarray) -> bool:
        refused.append(q)
        return len(refused) > 2

    for compiled in (True, False):
        refused.clear()
        res = ik.solve(arm, target, start, rng=np.random.default_rng(5), accept=refuse_twice, compiled=compiled)
        assert res.success and res.rejected == 2 and len(refused) == 3
        assert res.attempts >= 3
        assert not any(np.array_equal(res.q_rad, q) for q in refused[:2])
    never = ik.solve(arm, target, start, rng=np.random.default_rng(5), accept=lambda q: False,
                     options=ik.IkOptions(restarts=20))  # fmt: skip
    assert not never.success and never.attempts == 21 and never.rejected > 0
    assert "refused" in never.reason


def test_a_model_that_is_not_a_revolute_chain_is_refused():
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j1")
    j2 = model.addJoint(j1, pin.JointModelPX(), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])), "j2")
    model.addFrame(pin.Frame("tip", j2, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    with pytest.raises(ValueError, match="revolute"):
        SerialChain.from_model(model, model.getFrameId("tip"))
    branch = pin.Model()
    a = branch.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    branch.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "b")
    branch.addFrame(pin.Frame("tip", a, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    with pytest.raises(ValueError, match="serial chain"):
        SerialChain.from_model(branch, branch.getFrameId("tip"))


def test_an_unaligned_revolute_axis_is_read_from_the_model():
    model = pin.Model()
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    j1 = model.addJoint(0, pin.JointModelRevoluteUnaligned(axis), pin.SE3.Identity(), "j1")
    j2 = model.addJoint(j1, pin.JointModelRX(), pin.SE3(np.eye(3), np.array([0.0, 0.2, 0.1])), "j2")
    tip = model.addFrame(pin.Frame("tip", j2, 0, pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.05])), pin.FrameType.OP_FRAME))
    chain = SerialChain.from_model(model, tip)
    np.testing.assert_allclose(chain.axis[0], axis)
    data = model.createData()
    q = np.array([0.7, -1.1])
    jac = pin.computeFrameJacobian(model, data, q, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    p, r, got = ik_compiled.fk_jacobian(chain, q)
    np.testing.assert_allclose(p, data.oMf[tip].translation, atol=1e-12)
    np.testing.assert_allclose(r, data.oMf[tip].rotation, atol=1e-12)
    np.testing.assert_allclose(got, jac, atol=1e-12)


def test_queries_run_the_code_compiled_at_warm_up():
    """Every array and number reaches the compiled loop in the types of ``warm_up``: a query never
    compiles anew (~20 s, which stalled a cell's first plan when one matrix came in Fortran order)."""
    ik_compiled.warm_up()
    before = list(ik_compiled.run_attempts.signatures)
    assert len(before) == 1
    loose = ik.IkOptions(position_tolerance_m=1, orientation_tolerance_rad=1, damping=0, error_damping=0,
                         max_step_rad=2, progress_ratio=1, epsilon=1)  # fmt: skip
    rng = np.random.default_rng(6)
    for robot in ("baxter", "yumi"):
        for arm in RobotKinematics.load(robot).arms.values():
            for mode in IkMode:
                pose = arm.fk(arm.random_configuration(rng))
                # A target and a seed as views in Fortran order, as pinocchio and slicing give them.
                target = ik.IkTarget(type(pose)(np.asfortranarray(np.stack([pose.position_m] * 2).T)[:, 0],
                                                np.asfortranarray(pose.rotation)), mode)  # fmt: skip
                seed = np.asfortranarray(np.stack([arm.home_rad, arm.home_rad]).T)[:, 1]
                for options in (ik.IkOptions(), loose):
                    ik.solve(arm, target, seed, rng=rng, options=options)
    assert ik_compiled.run_attempts.signatures == before
