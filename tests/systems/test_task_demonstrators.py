import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from wbil.systems.task_demonstrators import (
    MAX_APPROACH_ERROR_M,
    ApproachErrorOf,
    MakeDemonstrator,
    StyleOf,
    TaskLayout,
)


def _ClothLayout() -> TaskLayout:
    """A cloth layout as TaskLayoutOf gives it: the end effectors' start poses and the tab."""
    X_WE = {
        "right_hand": RigidTransform(RollPitchYaw(0.0, -1.2, 0.3), [0.25, -0.3, 0.85]),
        "left_hand": RigidTransform(RollPitchYaw(0.0, -1.2, -0.3), [0.25, 0.3, 0.85]),
        "right_foot": RigidTransform([0.0, -0.1, 0.1]),
        "left_foot": RigidTransform([0.0, 0.1, 0.1]),
    }
    return TaskLayout(X_WEndEffector=X_WE, objects={"cloth_grasp_tab": RigidTransform([0.31, 0.02, 0.74])})


def test_approach_error_misplaces_the_first_reach_only_and_is_recorded():
    seed, size = 50, 0.04
    layout = _ClothLayout()
    plain, plain_style = MakeDemonstrator("cloth", layout, seed)
    erring, erring_style = MakeDemonstrator("cloth", layout, seed, approach_error_m=size)
    ex, ey = ApproachErrorOf(seed, size)
    assert 0.0 < max(abs(ex), abs(ey)) <= size
    # The style is the seed's either way; the error is recorded beside it.
    assert "approach_error" not in plain_style
    assert erring_style == plain_style | {"approach_error": [ex, ey]}
    assert ApproachErrorOf(seed, size) == (ex, ey)  # drawn from the seed, reproducibly

    style = StyleOf(seed)
    t_reached = 0.5 + 0.3 + 3.0 * style.slowness  # wait, record press, the 3 s reach
    t_corrected = t_reached + 1.5 * style.slowness  # the correcting move to above the tab

    def Hand(operator, t):
        return operator.StateAt(t).X_C["right_hand"].translation()

    # At the end of the reach the operator's hand is off by the error (operator frame:
    # robot displacement / the TargetPoseGenerator's scale), in x and y only.
    np.testing.assert_allclose(
        Hand(erring, t_reached) - Hand(plain, t_reached), np.array([ex, ey, 0.0]) / layout.hand_scale, atol=1e-12
    )
    # Before the reach and from the correction on, both operators are the same.
    for t in [0.0, 0.8, t_corrected, t_corrected + 1.0, t_corrected + 5.0, plain.end_time]:
        np.testing.assert_allclose(Hand(erring, t), Hand(plain, t), atol=1e-12)
    assert erring.end_time == plain.end_time


def test_approach_error_draws_stay_in_range_and_differ_between_seeds():
    errors = np.array([ApproachErrorOf(seed, 0.03) for seed in range(200)])
    assert np.all(np.abs(errors) <= 0.03)
    # Uniform per axis: both signs and most of the range on each; a different draw per seed.
    assert errors.min(axis=0).max() < -0.025 and errors.max(axis=0).min() > 0.025
    assert len({tuple(e) for e in errors}) == 200


def test_approach_error_is_refused_where_it_is_not_implemented_or_out_of_range():
    layout = _ClothLayout()
    with pytest.raises(ValueError, match="cloth only"):
        MakeDemonstrator("trash_can", layout, 0, approach_error_m=0.02)
    for bad in (-0.01, float("nan"), MAX_APPROACH_ERROR_M + 0.01):
        with pytest.raises(ValueError, match="approach_error_m"):
            MakeDemonstrator("cloth", layout, 0, approach_error_m=bad)
