import numpy as np
import pytest
from pydrake.multibody.tree import BodyIndex
from wbil.systems.scheduled_push import ScheduledPush


def test_force_only_inside_its_window():
    dut = ScheduledPush(BodyIndex(1), [(1.0, 0.2, [100.0, 0.0, 0.0])])
    context = dut.CreateDefaultContext()
    for time, expected in ((0.5, 0.0), (1.1, 100.0), (1.25, 0.0)):
        context.SetTime(time)
        (push,) = dut.get_output_port().Eval(context)
        assert push.body_index == BodyIndex(1)
        np.testing.assert_allclose(push.F_Bq_W.translational(), [expected, 0, 0])


def test_rejects_bad_push():
    with pytest.raises(ValueError):
        ScheduledPush(BodyIndex(1), [(0.0, 1.0, [np.nan, 0, 0])])
