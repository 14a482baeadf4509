"""ContactMonitor (diagrams/simulate.py): what the robot touches, its feet's slide, its wrists' peak force."""

import numpy as np
from pydrake.math import RigidTransform
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.simulate import ContactMonitor, FallMonitor
from wbil.diagrams.station import MakeStation


def _Cloth():
    scenario = LoadScenario("cloth")
    scenario.camera.enabled = False
    station, info = MakeStation(scenario, seed=0)
    context = station.CreateDefaultContext()
    plant = info.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, info.q_initial)
    pelvis = info.joints.pelvis
    query_port = station.GetOutputPort("query_object")
    monitor = ContactMonitor(info)

    def Sample(t):
        monitor.Sample(t, query_port.Eval(context).ComputePointPairPenetration(), plant_context, station, context)

    def MoveBase(dx, dz=0.0):
        X = plant.EvalBodyPoseInWorld(plant_context, pelvis)
        plant.SetFreeBodyPose(plant_context, pelvis, RigidTransform(X.rotation(), X.translation() + [dx, 0.0, dz]))

    def Pairs():
        return query_port.Eval(context).ComputePointPairPenetration()

    Sample.info, Sample.pairs = info, Pairs
    Sample.pelvis_height = lambda: plant.EvalBodyPoseInWorld(plant_context, pelvis).translation()[2]
    return monitor, Sample, MoveBase


def test_standing_robot_touches_nothing_and_a_base_shift_slides_both_feet():
    monitor, Sample, MoveBase = _Cloth()
    # The reset posture's soles rest on the floor; 2 mm lower they touch it in the query.
    MoveBase(0.0, -0.002)
    Sample(0.0)
    Sample(0.02)
    summary = monitor.Summary()
    assert summary["scene"] == {}
    assert summary["foot_slide_m"] == {"right": 0.0, "left": 0.0}
    # The whole robot moves 5 cm forward with its soles on the ground: each foot slid 5 cm.
    MoveBase(0.05)
    Sample(0.04)
    slide = monitor.Summary()["foot_slide_m"]
    assert abs(slide["right"] - 0.05) < 1e-6 and abs(slide["left"] - 0.05) < 1e-6, slide
    forces = monitor.Summary()["peak_wrist_force"]
    assert set(forces) == {"right", "left"}
    assert all(np.isfinite(f["force_n"]) and f["force_n"] >= 0.0 for f in forces.values())


def test_a_thigh_against_the_table_is_a_scene_contact_with_its_first_time_and_duration():
    monitor, Sample, MoveBase = _Cloth()
    Sample(0.0)
    # The table's front edge is 0.25 m ahead of the robot (cloth table at x 0.55, 0.60 deep):
    # 25 cm forward puts the legs into it.
    MoveBase(0.25)
    Sample(0.02)
    Sample(0.04)
    Sample(0.06)
    scene = monitor.Summary()["scene"]
    legs = {key: entry for key, entry in scene.items() if "LEG" in key and key.endswith("/cloth_table")}
    assert legs, scene
    for entry in legs.values():
        # Each sample in contact counts the time since the one before: 3 x 0.02 s.
        assert entry["first_s"] == 0.02 and abs(entry["duration_s"] - 0.06) < 1e-9


def test_fall_monitor_reads_the_same_pairs_a_link_on_the_ground_is_a_fall_the_soles_are_not():
    _, Sample, MoveBase = _Cloth()
    falls = FallMonitor(Sample.info)
    MoveBase(0.0, -0.002)  # the soles in the ground's query, as standing
    assert falls.GroundContacts(Sample.pairs()) == []
    assert not falls.Fell(Sample.pelvis_height(), Sample.pairs())
    # Sunk 0.5 m: the shins are in the floor and the pelvis below 0.55 m.
    MoveBase(0.0, -0.5)
    names = falls.GroundContacts(Sample.pairs())
    assert names and not any(name.endswith("_FOOT") for name in names), names
    assert falls.Fell(Sample.pelvis_height(), Sample.pairs())
