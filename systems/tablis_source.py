"""The operator side of teleoperation: the ports every TablisSource shares.

TABLIS (the paper's exoskeleton cockpit) measures the operator's four end-effector
poses, two triggers and ten buttons, and renders the robot's end-effector wrenches
back (bilateral control). Every operator source in wbil (scripted demonstrator,
Meshcat, LCM device, replay) is a LeafSystem deriving from ``TablisSource``, so a
diagram can take any of them:

- output ``operator_state``: an OperatorState (systems/messages.py);
- output ``source_status``: a TablisSourceStatus (received / rejected / stale);
- input ``feedback`` (optional): an OperatorFeedback, the wrenches to render.

A subclass calls ``super().__init__()`` first, then declares its own state and
events, and implements ``_CalcOperatorState`` (and, if it tracks one, overrides
``_CalcSourceStatus``).
"""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from wbil.systems.messages import OperatorFeedback, OperatorState, TablisSourceStatus


class TablisSource(LeafSystem):
    """Base class of the operator sources: declares the shared ports.

    .. pydrake_system::

        name: TablisSource
        input_ports:
        - feedback (optional)
        output_ports:
        - operator_state
        - source_status
    """

    def __init__(self):
        super().__init__()
        self._feedback_port = self.DeclareAbstractInputPort(
            name="feedback", model_value=AbstractValue.Make(OperatorFeedback())
        )
        self.DeclareAbstractOutputPort(
            "operator_state", alloc=lambda: AbstractValue.Make(OperatorState()), calc=self._CalcOperatorState
        )
        self.DeclareAbstractOutputPort(
            "source_status", alloc=lambda: AbstractValue.Make(TablisSourceStatus()), calc=self._CalcSourceStatus
        )

    def EvalFeedback(self, context) -> OperatorFeedback | None:
        """The feedback wrenches, or None while the port is not connected."""
        if not self._feedback_port.HasValue(context):
            return None
        return self._feedback_port.Eval(context)

    def _CalcOperatorState(self, context, output):
        raise NotImplementedError(f"{type(self).__name__} must implement _CalcOperatorState")

    def _CalcSourceStatus(self, context, output):
        output.set_value(TablisSourceStatus())
