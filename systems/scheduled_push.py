"""Scheduled external pushes on a body (disturbance tests)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem


class ScheduledPush(LeafSystem):
    """Applies world-frame forces at a body's origin during given time windows.

    .. pydrake_system::

        name: ScheduledPush
        output_ports:
        - applied_spatial_force

    Args:
        body_index: the pushed body.
        pushes: (start_s, duration_s, force_W (3,)) tuples.
    """

    def __init__(self, body_index, pushes):
        super().__init__()
        self._body_index = body_index
        self._pushes = [(float(s), float(d), np.asarray(f, dtype=float)) for s, d, f in pushes]
        for _, duration, force in self._pushes:
            if duration < 0 or force.shape != (3,) or not np.all(np.isfinite(force)):
                raise ValueError("a push needs a non-negative duration and a finite 3-vector force")
        self.DeclareAbstractOutputPort(
            name="applied_spatial_force",
            alloc=lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            calc=self._CalcForces,
        )

    def ForceAt(self, time: float) -> np.ndarray:
        total = np.zeros(3)
        for start, duration, force in self._pushes:
            if start <= time < start + duration:
                total += force
        return total

    def _CalcForces(self, context, output):
        push = ExternallyAppliedSpatialForce()
        push.body_index = self._body_index
        push.p_BoBq_B = np.zeros(3)
        push.F_Bq_W = SpatialForce(np.zeros(3), self.ForceAt(context.get_time()))
        output.set_value([push])
