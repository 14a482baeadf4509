import numpy as np
import pytest
from wbil.models.jaxon import MakeControllerPlant, ResetPosture, RobotJoints
from wbil.systems.foot_step_commander import FootStepCommander, FootStepCommanderParams
from wbil.systems.messages import DOUBLE_SUPPORT, RIGHT_SUPPORT, ContactMode
from wbil.systems.scripted_joint_command import ScriptedJointCommand, ScriptParams


@pytest.fixture(scope="module")
def setup():
    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    q0 = joints.FromDict(ResetPosture())
    return joints, q0


def _LiftLeft(q0, height):
    script = ScriptedJointCommand("one_leg", q0, ScriptParams(lift_height=height, start_time=0.0, lift_time=1.0))
    return script.CommandAt(1.0)  # fully lifted by `height`


def test_commanded_foot_heights(setup):
    joints, q0 = setup
    dut = FootStepCommander(q_initial=q0)
    X_PL, X_PR = dut.FeetInPelvis(_LiftLeft(q0, 0.08))
    assert X_PL.translation()[2] - X_PR.translation()[2] == pytest.approx(0.08, abs=1e-6)
    assert X_PL.translation()[0] == pytest.approx(X_PR.translation()[0], abs=1e-6)


def test_switch_with_hysteresis_and_dwell(setup):
    joints, q0 = setup
    dut = FootStepCommander(FootStepCommanderParams(min_dwell=0.5), q_initial=q0)
    mode = ContactMode()
    assert dut.NextMode(mode, q0, 0.0).mode == DOUBLE_SUPPORT
    # 5 cm: below the 6 cm threshold, still two legs.
    mode = dut.NextMode(mode, _LiftLeft(q0, 0.05), 1.0)
    assert mode.mode == DOUBLE_SUPPORT and mode.switches == 0
    # 7 cm: stand on the right foot.
    mode = dut.NextMode(mode, _LiftLeft(q0, 0.07), 2.0)
    assert mode.mode == RIGHT_SUPPORT and mode.switches == 1
    assert mode.contact_links() == ["right"]
    # Back to 3 cm: not level yet, stays on one leg (hysteresis).
    mode = dut.NextMode(mode, _LiftLeft(q0, 0.03), 3.0)
    assert mode.mode == RIGHT_SUPPORT
    # Level but inside the dwell time: stays.
    quick = dut.NextMode(mode, q0, 2.1)
    assert quick.mode == RIGHT_SUPPORT
    # Level, and the dwell has passed: two legs again.
    mode = dut.NextMode(mode, q0, 4.0)
    assert mode.mode == DOUBLE_SUPPORT and mode.switches == 2
    assert mode.contact_links() == ["left", "right"]


def test_no_return_while_the_feet_are_apart_in_x(setup):
    joints, q0 = setup
    dut = FootStepCommander(q_initial=q0)
    mode = dut.NextMode(ContactMode(), _LiftLeft(q0, 0.08), 1.0)
    assert mode.mode == RIGHT_SUPPORT
    # The left foot put down level with the right one but ahead of it: the same hip
    # pitch with a straight knee puts the ankle at the same height, 0.76 sin(9 deg) ahead.
    i2, i3, i4 = (joints.index(f"LLEG_JOINT{k}") for k in (2, 3, 4))
    q = q0.copy()
    q[i3] = 0.0
    q[i4] = -q[i2]
    X_PL, X_PR = dut.FeetInPelvis(q)
    d = X_PL.translation() - X_PR.translation()
    assert abs(d[2]) < 1e-4 and d[0] > 0.05
    assert dut.NextMode(mode, q, 3.0).mode == RIGHT_SUPPORT
    # Put back under the hip: two legs again.
    assert dut.NextMode(mode, q0, 3.0).mode == DOUBLE_SUPPORT


def test_context_level_update(setup):
    joints, q0 = setup
    dut = FootStepCommander(q_initial=q0)
    context = dut.CreateDefaultContext()
    dut.get_input_port().FixValue(context, _LiftLeft(q0, 0.1))
    context.SetTime(1.0)
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(dut, context)
    simulator.AdvanceTo(1.05)
    assert dut.get_output_port().Eval(context).mode == RIGHT_SUPPORT
    # A non-finite command keeps the mode.
    bad = np.full(joints.num_joints, np.nan)
    dut.get_input_port().FixValue(context, bad)
    simulator.AdvanceTo(2.0)
    assert dut.get_output_port().Eval(context).mode == RIGHT_SUPPORT


def test_height_difference_is_measured_in_the_feet_frames_not_the_tilted_pelvis(setup):
    """The OPG may roll the pelvis over the stance foot; a lifted foot must still count."""
    from pydrake.math import RigidTransform, RotationMatrix

    joints, q0 = setup
    dut = FootStepCommander(q_initial=q0)
    X_PL, X_PR = dut.FeetInPelvis(_LiftLeft(q0, 0.08))
    # The same feet seen from a pelvis rolled 0.3 rad (as the OPG tilts it over the stance foot).
    X_TP = RigidTransform(RotationMatrix.MakeXRotation(-0.3))
    tilted = (X_TP @ X_PL, X_TP @ X_PR)
    assert abs(tilted[0].translation()[2] - tilted[1].translation()[2]) < 0.06  # no switch in P
    dut.FeetInPelvis = lambda q: tilted
    mode = dut.NextMode(ContactMode(), q0, 1.0)
    assert mode.mode == RIGHT_SUPPORT
