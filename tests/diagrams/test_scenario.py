import pytest
from wbil.diagrams.scenario import (
    BuiltinScenarioNames,
    LoadScenario,
    LoadScenarioFromString,
    RealTimeProfile,
    ScenarioError,
)


def test_builtin_scenarios_load():
    names = BuiltinScenarioNames()
    assert "stand" in names
    for name in names:
        scenario = LoadScenario(name)
        assert scenario.name == name
        assert scenario.plant.time_step > 0


def test_defaults():
    scenario = LoadScenarioFromString("name: x")
    assert scenario.plant.time_step == 0.001
    assert scenario.plant.discrete_contact_approximation == "sap"
    assert scenario.camera.width == 128 and scenario.camera.height == 96


def test_realtime_profile_changes_the_plant_step_and_the_wbc_rate_of_a_copy():
    from wbil.diagrams.teleop import MakeTeleopDiagram

    scenario = LoadScenario("box_lift")
    fast = RealTimeProfile(scenario)
    assert (fast.plant.time_step, fast.controller.wbc_rate_hz) == (0.002, 250.0)
    assert (scenario.plant.time_step, scenario.controller.wbc_rate_hz) == (0.001, 500.0)  # untouched
    # The rest of the scenario is the task's own.
    assert fast.plant.discrete_contact_approximation == "sap" and fast.objects == scenario.objects
    assert fast.controller.opg_com_weight == scenario.controller.opg_com_weight == 30.0
    diagram, info = MakeTeleopDiagram(fast, seed=0)
    assert info.station.plant.time_step() == 0.002
    assert diagram.GetSubsystemByName("whole_body_controller").params.period == pytest.approx(0.004)
    # The cloth is refused (its scripted runs missed grasps and fell at 2 ms).
    with pytest.raises(ScenarioError, match="real-time profile is not for the cloth task"):
        RealTimeProfile(LoadScenario("cloth"))


def test_unknown_field_names_file_and_path():
    with pytest.raises(ScenarioError, match=r"my\.yaml: unknown field 'robot\.pelvis_heigth'"):
        LoadScenarioFromString("robot: {pelvis_heigth: 1.0}", source="my.yaml")
    with pytest.raises(ScenarioError, match=r"objects\[0\]\.colour"):
        LoadScenarioFromString("objects: [{kind: box, colour: red}]", source="my.yaml")
    with pytest.raises(ScenarioError, match=r"plant\.time_stepp"):
        LoadScenarioFromString("plant: {time_stepp: 0.1}", source="my.yaml")


def test_malformed_yaml_and_bad_values():
    with pytest.raises(ScenarioError, match="my.yaml: malformed YAML .line 1"):
        LoadScenarioFromString("name: [x", source="my.yaml")
    with pytest.raises(ScenarioError, match="my.yaml: .*could not convert"):
        LoadScenarioFromString("duration_s: abc", source="my.yaml")
    with pytest.raises(ScenarioError, match=r"controller\.hand_press_limit_n"):
        LoadScenarioFromString("controller: {hand_press_limit_n: -1.0}", source="my.yaml")
    unlimited = LoadScenarioFromString("controller: {hand_press_limit_n: .inf}")
    assert unlimited.controller.hand_press_limit_n == float("inf")
    with pytest.raises(ScenarioError, match=r"objects\[0\]\.kind"):
        LoadScenarioFromString("objects: [{kind: piano}]", source="my.yaml")
    with pytest.raises(ScenarioError, match="time_step"):
        LoadScenarioFromString("plant: {time_step: 0}", source="my.yaml")


def test_approach_error_loads_and_is_checked():
    assert LoadScenarioFromString("name: x").teleop.approach_error_m == 0.0
    scenario = LoadScenarioFromString("task: cloth\nteleop: {approach_error_m: 0.04}")
    assert scenario.teleop.approach_error_m == 0.04
    for bad in ("-0.01", "0.5", ".nan"):
        with pytest.raises(ScenarioError, match=r"my.yaml: field 'teleop.approach_error_m': must be within"):
            LoadScenarioFromString(f"task: cloth\nteleop: {{approach_error_m: {bad}}}", source="my.yaml")
    with pytest.raises(ScenarioError, match="teleop.approach_error_m': is for the cloth demonstrator only"):
        LoadScenarioFromString("task: box_lift\nteleop: {approach_error_m: 0.02}", source="my.yaml")


def test_unknown_name_lists_builtins(tmp_path):
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'.*stand"):
        LoadScenario("nope")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        LoadScenario(str(tmp_path / "missing.yaml"))


def test_controller_opg_settings_are_checked():
    controller = LoadScenarioFromString(
        "controller: {opg_com_weight: 30.0, opg_joint_limits: {RLEG_JOINT3: [0.25, 1.0]}}"
    ).controller
    assert controller.opg_com_weight == 30.0 and controller.opg_joint_limits == {"RLEG_JOINT3": [0.25, 1.0]}
    assert LoadScenarioFromString("name: x").controller.opg_com_weight is None
    with pytest.raises(ScenarioError, match=r"controller\.opg_com_weight"):
        LoadScenarioFromString("controller: {opg_com_weight: 0.0}")
    controller = LoadScenarioFromString("controller: {opg_root_orientation_weight: 20.0}").controller
    assert controller.opg_root_orientation_weight == 20.0
    assert LoadScenarioFromString("name: x").controller.opg_root_orientation_weight is None
    with pytest.raises(ScenarioError, match=r"controller\.opg_root_orientation_weight"):
        LoadScenarioFromString("controller: {opg_root_orientation_weight: -1.0}")
    assert LoadScenarioFromString("training: {command_hold: 0.5}").training.command_hold == 0.5
    assert LoadScenarioFromString("name: x").training.command_hold is None
    with pytest.raises(ScenarioError, match=r"training\.command_hold"):
        LoadScenarioFromString("training: {command_hold: 2.0}")
    assert LoadScenarioFromString("training: {command_hold_joints: hands}").training.command_hold_joints == "hands"
    assert LoadScenarioFromString("name: x").training.command_hold_joints is None
    with pytest.raises(ScenarioError, match=r"training\.command_hold_joints.*'arms' is not one of"):
        LoadScenarioFromString("training: {command_hold_joints: arms}")
    assert LoadScenarioFromString("training: {layout_latent_weight: 0.05}").training.layout_latent_weight == 0.05
    assert LoadScenarioFromString("name: x").training.layout_latent_weight is None
    for bad in ("-0.1", ".nan"):
        with pytest.raises(ScenarioError, match=r"training\.layout_latent_weight"):
            LoadScenarioFromString(f"training: {{layout_latent_weight: {bad}}}")
    target = LoadScenarioFromString("training: {layout_latent_target: place_and_grasp_offset}").training
    assert target.layout_latent_target == "place_and_grasp_offset"
    assert LoadScenarioFromString("name: x").training.layout_latent_target is None
    with pytest.raises(ScenarioError, match=r"training\.layout_latent_target.*'hand' is not one of"):
        LoadScenarioFromString("training: {layout_latent_target: hand}")
    onset = LoadScenarioFromString("training: {onset_weight: 5.0, onset_stops: grasp}").training
    assert (onset.onset_weight, onset.onset_stops) == (5.0, "grasp")
    assert LoadScenarioFromString("name: x").training.onset_weight is None
    for bad in ("-1.0", ".nan", ".inf"):
        with pytest.raises(ScenarioError, match=r"training\.onset_weight"):
            LoadScenarioFromString(f"training: {{onset_weight: {bad}}}")
    with pytest.raises(ScenarioError, match=r"training\.onset_stops.*'some' is not one of"):
        LoadScenarioFromString("training: {onset_stops: some}")
    assert LoadScenarioFromString("training: {onset_joints: body}").training.onset_joints == "body"
    with pytest.raises(ScenarioError, match=r"training\.onset_joints.*'arms' is not one of"):
        LoadScenarioFromString("training: {onset_joints: arms}")
    assert LoadScenarioFromString("training: {ensemble: 8}").training.ensemble == 8
    assert LoadScenarioFromString("name: x").training.ensemble is None
    for bad in ("0", "-2", "2.5"):
        with pytest.raises(ScenarioError, match=r"ensemble"):
            LoadScenarioFromString(f"training: {{ensemble: {bad}}}")
    assert LoadScenarioFromString("training: {ensemble: 6, select_members: 4}").training.select_members == 4
    assert LoadScenarioFromString("training: {grasp_clock_s: 2.0}").training.grasp_clock_s == 2.0
    with pytest.raises(ScenarioError, match=r"training\.grasp_clock_s"):
        LoadScenarioFromString("training: {grasp_clock_s: -1.0}")
    for bad in (
        "training: {select_members: 5}",
        "training: {ensemble: 6, select_members: 7}",
        "training: {select_members: -1}",
    ):
        with pytest.raises(ScenarioError, match=r"training\.select_members.*within \[0, [46]\]"):
            LoadScenarioFromString(bad)
    with pytest.raises(ScenarioError, match=r"controller\.opg_joint_limits\.KNEE': unknown joint"):
        LoadScenarioFromString("controller: {opg_joint_limits: {KNEE: [0.25, 1.0]}}")
    with pytest.raises(ScenarioError, match=r"controller\.opg_joint_limits\.RLEG_JOINT3"):
        LoadScenarioFromString("controller: {opg_joint_limits: {RLEG_JOINT3: [1.0, 0.25]}}")
