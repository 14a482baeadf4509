import math
import struct

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from wbil.systems.meshcat_tablis_source import (
    GAMEPAD_BUTTONS,
    MESHCAT_BUTTON_KEYS,
    ButtonHolds,
    MeshcatTablisSource,
    MeshcatTablisSourceParams,
    UpdateButtonHolds,
)
from wbil.systems.messages import END_EFFECTORS, OPERATOR_BUTTONS
from wbil.systems.scripted_operator import OPERATOR_START


def _Pack(obj) -> bytes:
    """A minimal msgpack encoder (the browser's message format) for injected test messages."""
    if isinstance(obj, bool):
        return b"\xc3" if obj else b"\xc2"
    if isinstance(obj, int):
        return bytes([obj]) if 0 <= obj < 128 else b"\xd3" + struct.pack(">q", obj)
    if isinstance(obj, float):
        return b"\xcb" + struct.pack(">d", obj)
    if isinstance(obj, str):
        data = obj.encode()
        return b"\xd9" + bytes([len(data)]) + data
    if isinstance(obj, list):
        return b"\xdc" + struct.pack(">H", len(obj)) + b"".join(_Pack(x) for x in obj)
    if isinstance(obj, dict):
        return b"\xde" + struct.pack(">H", len(obj)) + b"".join(_Pack(k) + _Pack(v) for k, v in obj.items())
    raise TypeError(type(obj))


def _Click(meshcat, name):
    meshcat._InjectWebsocketMessage(message=_Pack({"type": "button", "name": name}))


def _SetGamepad(meshcat, axes, pressed=()):
    values = [1.0 if i in pressed else 0.0 for i in range(17)]
    gamepad = {"index": 0, "button_values": values, "axes": [float(a) for a in axes]}
    meshcat._InjectWebsocketMessage(message=_Pack({"type": "gamepad", "name": "", "gamepad": gamepad}))


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


@pytest.fixture
def source(meshcat):
    dut = MeshcatTablisSource(meshcat, MeshcatTablisSourceParams(period=0.02, hold_time=0.3))
    simulator = Simulator(dut)
    simulator.Initialize()
    yield dut, simulator
    dut.Delete()


def _State(dut, simulator):
    return dut.GetOutputPort("operator_state").Eval(simulator.get_context())


def test_controls_exist_with_their_keys_and_are_deleted(meshcat):
    dut = MeshcatTablisSource(meshcat, MeshcatTablisSourceParams(prefix="test/"))
    sliders = set(meshcat.GetSliderNames())
    for name in END_EFFECTORS:
        for axis in ("dx", "dy", "dz"):
            assert dut.slider_name(name, axis) in sliders
    assert dut.slider_name("right_hand", "yaw") in sliders and dut.slider_name("left_hand", "trigger") in sliders
    assert {dut.button_name(b) for b in OPERATOR_BUTTONS} <= set(meshcat.GetButtonNames())
    assert set(MESHCAT_BUTTON_KEYS) == set(OPERATOR_BUTTONS) == set(GAMEPAD_BUTTONS)
    assert len(set(MESHCAT_BUTTON_KEYS.values())) == 10 and len(set(GAMEPAD_BUTTONS.values())) == 10
    # Meshcat refuses to rebind a button to another key: the keys are the ones of the map.
    with pytest.raises(RuntimeError):
        meshcat.AddButton(name=dut.button_name("Lb-1"), keycode="KeyZ")
    meshcat.AddButton(name=dut.button_name("Lb-1"), keycode=MESHCAT_BUTTON_KEYS["Lb-1"])
    with pytest.raises(ValueError, match="prefix"):
        MeshcatTablisSource(meshcat, MeshcatTablisSourceParams(prefix="test/"))
    dut.Delete()
    assert not any(name.startswith("test/") for name in meshcat.GetSliderNames() + meshcat.GetButtonNames())


def test_sliders_move_the_poses(source, meshcat):
    dut, simulator = source
    state = _State(dut, simulator)
    assert state.valid
    for name in END_EFFECTORS:
        assert state.X_C[name].IsNearlyEqualTo(OPERATOR_START[name], 1e-12)
    meshcat.SetSliderValue(dut.slider_name("right_hand", "dx"), 0.1)
    meshcat.SetSliderValue(dut.slider_name("right_hand", "dz"), -0.2)
    meshcat.SetSliderValue(dut.slider_name("left_foot", "dz"), 0.05)
    meshcat.SetSliderValue(dut.slider_name("left_hand", "yaw"), 0.5)
    meshcat.SetSliderValue(dut.slider_name("right_hand", "trigger"), 0.7)
    # Foot sliders are narrower: clamped by Meshcat to +-0.2 m.
    meshcat.SetSliderValue(dut.slider_name("right_foot", "dx"), 0.9)
    simulator.AdvanceTo(0.05)
    state = _State(dut, simulator)
    p_right = state.X_C["right_hand"].translation() - OPERATOR_START["right_hand"].translation()
    np.testing.assert_allclose(p_right, [0.1, 0.0, -0.2], atol=1e-9)
    p_foot = state.X_C["left_foot"].translation() - OPERATOR_START["left_foot"].translation()
    np.testing.assert_allclose(p_foot, [0.0, 0.0, 0.05], atol=1e-9)
    x_foot = state.X_C["right_foot"].translation()[0] - OPERATOR_START["right_foot"].translation()[0]
    assert x_foot == pytest.approx(0.2)
    yaw = RollPitchYaw(state.X_C["left_hand"].rotation()).yaw_angle()
    assert yaw == pytest.approx(0.5, abs=1e-9)
    assert state.triggers == pytest.approx((0.0, 0.7))


def test_a_click_reads_pressed_for_the_hold_time_and_combos_overlap(source, meshcat):
    dut, simulator = source
    simulator.AdvanceTo(0.1)
    _Click(meshcat, dut.button_name("Lb-2"))
    simulator.AdvanceTo(0.2)
    _Click(meshcat, dut.button_name("Lb-3"))
    simulator.AdvanceTo(0.3)
    pressed = _State(dut, simulator).buttons
    assert pressed[OPERATOR_BUTTONS.index("Lb-2")] and pressed[OPERATOR_BUTTONS.index("Lb-3")]
    assert sum(pressed) == 2
    simulator.AdvanceTo(0.45)  # Lb-2 clicked at the 0.1 s tick: released after 0.3 s
    pressed = _State(dut, simulator).buttons
    assert not pressed[OPERATOR_BUTTONS.index("Lb-2")] and pressed[OPERATOR_BUTTONS.index("Lb-3")]
    simulator.AdvanceTo(0.6)
    assert not any(_State(dut, simulator).buttons)


def test_gamepad_sticks_move_the_hands_and_buttons_press(source, meshcat):
    dut, simulator = source
    speed = dut.params.gamepad_speed
    # Right stick fully up: the right hand moves forward at gamepad_speed.
    _SetGamepad(meshcat, axes=[0.0, 0.0, 0.0, -1.0], pressed={GAMEPAD_BUTTONS["Rb-1"], 6})
    simulator.AdvanceTo(1.0)
    state = _State(dut, simulator)
    moved = state.X_C["right_hand"].translation() - OPERATOR_START["right_hand"].translation()
    np.testing.assert_allclose(moved, [speed * 1.0, 0.0, 0.0], atol=speed * 0.021)
    assert state.buttons[OPERATOR_BUTTONS.index("Rb-1")] and sum(state.buttons) == 1
    assert state.triggers[0] == 1.0
    # Left bumper held: the left stick's up moves the left hand up; left stick left -> +y.
    _SetGamepad(meshcat, axes=[-1.0, -1.0, 0.0, 0.0], pressed={4})
    simulator.AdvanceTo(1.5)
    left = _State(dut, simulator).X_C["left_hand"].translation() - OPERATOR_START["left_hand"].translation()
    np.testing.assert_allclose(left, [0.0, speed * 0.5, speed * 0.5], atol=speed * 0.021)
    # Small deflections are in the dead zone; a stick click recenters.
    _SetGamepad(meshcat, axes=[0.1, 0.1, 0.0, 0.0], pressed={10})
    simulator.AdvanceTo(1.6)
    state = _State(dut, simulator)
    assert state.X_C["left_hand"].IsNearlyEqualTo(OPERATOR_START["left_hand"], 1e-12)
    assert not state.buttons[OPERATOR_BUTTONS.index("Rb-1")]  # released 0.5 s ago
    _SetGamepad(meshcat, axes=[0.0] * 4)


def test_button_holds_helper():
    holds = ButtonHolds()
    zeros, up = [0] * 10, [False] * 10
    holds, pressed = UpdateButtonHolds(holds, 0.0, zeros, up, hold_time=0.3)
    assert not any(pressed)
    clicks = list(zeros)
    clicks[1] = 1
    holds, pressed = UpdateButtonHolds(holds, 0.1, clicks, up, hold_time=0.3)
    assert pressed[1] and sum(pressed) == 1
    holds, pressed = UpdateButtonHolds(holds, 0.39, clicks, up, hold_time=0.3)
    assert pressed[1]
    holds, pressed = UpdateButtonHolds(holds, 0.41, clicks, up, hold_time=0.3)
    assert not pressed[1]
    # Held (gamepad) buttons stay pressed, and for hold_time after release.
    down = list(up)
    down[7] = True
    holds, pressed = UpdateButtonHolds(holds, 1.0, clicks, down, hold_time=0.3)
    assert pressed[7]
    holds, pressed = UpdateButtonHolds(holds, 1.2, clicks, up, hold_time=0.3)
    assert pressed[7]
    holds, pressed = UpdateButtonHolds(holds, 1.31, clicks, up, hold_time=0.3)
    assert not pressed[7]
    # A count that went down (button re-added) is a new baseline, not a click.
    holds, pressed = UpdateButtonHolds(holds, 2.0, zeros, up, hold_time=0.3)
    assert not any(pressed) and holds.clicks == tuple(zeros)
    assert holds.last_active[1] == pytest.approx(0.1) and math.isinf(ButtonHolds().last_active[0])
