import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from wbil.systems.support_polygon import (
    ClampIntoPolygon,
    ConvexHull,
    SignedMargin,
    SoleCorners,
    SupportPolygon,
    ZmpFromFootWrenches,
)

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def test_hull_and_margins():
    hull = ConvexHull(np.vstack([SQUARE, [[0.5, 0.5]]]))
    assert len(hull) == 4
    assert SignedMargin([0.5, 0.5], hull) == pytest.approx(0.5)
    assert SignedMargin([0.5, 0.1], hull) == pytest.approx(0.1)
    assert SignedMargin([1.5, 0.5], hull) == pytest.approx(-0.5)
    assert SignedMargin([2.0, 2.0], hull) == pytest.approx(-np.sqrt(2))
    np.testing.assert_allclose(ClampIntoPolygon([1.5, 0.5], hull, margin=0.1), [0.9, 0.5])
    np.testing.assert_allclose(ClampIntoPolygon([0.5, 0.5], hull, margin=0.1), [0.5, 0.5])


def test_two_feet_polygon():
    left = RigidTransform([0.0, 0.1, 0.0])
    right = RigidTransform([0.0, -0.1, 0.0])
    polygon = SupportPolygon([left, right])
    # The sole spans y +-0.065 about each ankle: the polygon is 0.33 m wide and 0.21 m long.
    assert SignedMargin([0.01, 0.0], polygon) == pytest.approx(0.105)
    assert SignedMargin([0.01, 0.16], polygon) == pytest.approx(0.005)
    yawed = SoleCorners(RigidTransform(RollPitchYaw(0, 0, np.pi / 2), [0, 0, 0]))
    assert np.max(yawed[:, 1]) == pytest.approx(0.115)


def test_zmp_from_vertical_forces_and_torques():
    feet = [RigidTransform([0.0, 0.1, 0.0]), RigidTransform([0.0, -0.1, 0.0])]
    # Pure vertical forces: the force-weighted average of the sensor points.
    zmp, fz = ZmpFromFootWrenches(feet, [np.r_[0, 0, 300, 0, 0, 0], np.r_[0, 0, 100, 0, 0, 0]], [0.0175, 0.0175])
    assert fz == pytest.approx(400)
    np.testing.assert_allclose(zmp[:2], [0.0, 0.05])
    # A force at a centre of pressure 3 cm ahead of the sensor: tau_y = -(0.03) f_z.
    f = 500.0
    zmp, _ = ZmpFromFootWrenches(feet[:1], [np.r_[0, 0, f, 0, -0.03 * f, 0]], [0.0])
    np.testing.assert_allclose(zmp[:2], [0.03, 0.1])
    # A horizontal force at a sensor above the sole moves the ZMP by h f_x / f_z.
    zmp, _ = ZmpFromFootWrenches(feet[:1], [np.r_[50.0, 0, f, 0, 0, 0]], [0.02])
    np.testing.assert_allclose(zmp[:2], [-0.02 * 50.0 / f, 0.1])
    zmp, fz = ZmpFromFootWrenches(feet[:1], [np.zeros(6)], [0.0])
    assert np.all(np.isnan(zmp)) and fz == 0
