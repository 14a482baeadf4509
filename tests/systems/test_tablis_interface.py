import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from wbil.models.jaxon import HAND_JOINT_NAMES, MakeControllerPlant, RobotJoints
from wbil.systems.messages import LEFT_SUPPORT, OPERATOR_BUTTONS, ContactMode, OperatorState
from wbil.systems.scripted_operator import OPERATOR_START
from wbil.systems.tablis_interface import TablisInterface


def _Operator(pressed=(), triggers=(0.0, 0.0), valid=True):
    buttons = tuple(name in pressed for name in OPERATOR_BUTTONS)
    return OperatorState(X_C=dict(OPERATOR_START), triggers=triggers, buttons=buttons, valid=valid)


class _Rig:
    def __init__(self):
        self.dut = TablisInterface()
        self.simulator = Simulator(self.dut)
        self.context = self.simulator.get_mutable_context()
        for port in ("operator_state",):
            self.dut.GetInputPort(port).FixValue(self.context, _Operator())
        self.simulator.AdvanceTo(0.5 * self.dut.params.period)
        self.ticks = 0

    def Tick(self, operator):
        self.dut.GetInputPort("operator_state").FixValue(self.context, operator)
        # One update event per tick: advance from mid-period to the next mid-period.
        self.ticks += 1
        self.simulator.AdvanceTo((self.ticks + 0.5) * self.dut.params.period)
        return self.dut.GetOutputPort("tablis_command").Eval(self.context)

    def Press(self, *buttons, **kw):
        self.Tick(_Operator(buttons, **kw))
        return self.Tick(_Operator((), **kw))


def test_lb1_toggles_pause_and_rb1_restarts_and_resumes():
    rig = _Rig()
    assert not rig.Tick(_Operator()).paused
    command = rig.Press("Lb-1")
    assert command.paused
    # Held down: acts once.
    rig.Tick(_Operator(("Lb-1",)))
    assert not rig.Tick(_Operator(("Lb-1",))).paused
    rig.Tick(_Operator())
    assert rig.Press("Lb-1").paused
    command = rig.Press("Rb-1")
    assert command.restart_count == 1 and not command.paused


def test_lb2_lb3_together_reset_the_pose_but_not_alone():
    rig = _Rig()
    assert rig.Press("Lb-2").reset_count == 0
    assert rig.Press("Lb-3").reset_count == 0
    rig.Tick(_Operator(("Lb-2",)))
    assert rig.Tick(_Operator(("Lb-2", "Lb-3"))).reset_count == 1
    assert rig.Tick(_Operator(("Lb-2", "Lb-3"))).reset_count == 1


def test_rb2_rb3_toggle_recording():
    rig = _Rig()
    command = rig.Press("Rb-2", "Rb-3")
    assert command.recording and command.record_count == 1
    command = rig.Press("Rb-2", "Rb-3")
    assert not command.recording and command.record_count == 2


def test_triggers_close_thumb_index_middle_and_lock_holds_90_deg():
    rig = _Rig()
    open_ = rig.Tick(_Operator(triggers=(0.0, 0.0))).q_fingers
    np.testing.assert_allclose(open_, 0.0)
    closed = rig.Tick(_Operator(triggers=(1.0, 0.5))).q_fingers
    half = len(HAND_JOINT_NAMES) // 2
    names = list(HAND_JOINT_NAMES)
    for side, a in ((0, 1.0), (1, 0.5)):
        for suffix in ("INDEX_JOINT0", "MIDDLE_JOINT0", "THUMB_JOINT1"):
            i = names.index(("R_" if side == 0 else "L_") + suffix)
            assert abs(closed[i]) > 0.4 * a
        assert closed[names.index("L_INDEX_JOINT0")] == pytest.approx(0.5 * closed[names.index("R_INDEX_JOINT0")])
    assert np.all(np.isfinite(closed)) and closed.shape == (2 * half,)
    # Right lock (Rb-4): index and middle at 90 deg with the trigger released.
    command = rig.Press("Rb-4")
    assert command.finger_lock == (True, False)
    q = command.q_fingers
    assert q[names.index("R_INDEX_JOINT0")] == pytest.approx(np.pi / 2)
    assert q[names.index("R_MIDDLE_JOINT0")] == pytest.approx(np.pi / 2)
    assert q[names.index("L_INDEX_JOINT0")] == pytest.approx(0.0)
    np.testing.assert_allclose(rig.dut.GetOutputPort("q_fingers_commanded").Eval(rig.context), q)


def test_invalid_operator_state_changes_nothing():
    rig = _Rig()
    before = rig.Tick(_Operator())
    after = rig.Tick(_Operator(("Lb-1", "Rb-1"), valid=False))
    assert after.paused == before.paused and after.restart_count == before.restart_count


def test_feedback_is_the_load_at_the_hand_in_the_cockpit_frame_and_lower_on_one_leg():
    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    rig = _Rig()
    q = joints.ResetPositions()
    x = np.concatenate([plant.GetPositionsFromArray(model, q), np.zeros(plant.num_velocities(model))])
    rig.dut.GetInputPort("state").FixValue(rig.context, x)
    # A 10 kg load hanging from the right hand: the sensor (hand frame) reads the load plus
    # the hand's weight pulling down; the feedback is the load alone.
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, model, plant.GetPositionsFromArray(model, q))
    sensor_body = plant.GetJointByName("RARM_FT_SENSOR_WELD", model).child_body()
    R_WS = sensor_body.EvalPoseInWorld(context).rotation().matrix()
    hand_mass = rig.dut._hand_mass["right_hand"]
    f_W = np.array([0.0, 0.0, -(10.0 + hand_mass) * 9.81])
    rig.dut.GetInputPort("right_wrist_wrench_measured").FixValue(
        rig.context, np.concatenate([R_WS.T @ f_W, np.zeros(3)])
    )
    rig.Tick(_Operator())
    feedback = rig.dut.GetOutputPort("feedback").Eval(rig.context)
    np.testing.assert_allclose(feedback.wrenches["right_hand"][3:], [0, 0, -98.1], atol=1e-6)
    assert "left_hand" not in feedback.wrenches
    rig.dut.GetInputPort("contact_mode").FixValue(rig.context, ContactMode(mode=LEFT_SUPPORT))
    rig.Tick(_Operator())
    feedback = rig.dut.GetOutputPort("feedback").Eval(rig.context)
    assert feedback.gain == pytest.approx(0.3)
    np.testing.assert_allclose(feedback.wrenches["right_hand"][3:], [0, 0, -0.3 * 98.1], atol=1e-6)
    assert isinstance(OPERATOR_START["right_hand"], RigidTransform)
