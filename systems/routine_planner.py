"""The routine planner: holds the robot's nominal path in its Context and offers it on a port."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.nominal_path import NominalPath


class RoutinePlanner(WitnessFreeLeafSystem):
    """Offers the current nominal path to a SpeedScaledTrajectorySource.

    .. pydrake_system::

        name: RoutinePlanner
        output_ports:
        - path

    The path (a `NominalPath`, from `plan_nominal_path`) is abstract state, so a new one can be
    handed over in a Context between or during runs with `set_path`, without rebuilding the
    Diagram; the trajectory source decides when it may take over (see its docstring). Today it
    holds the path it is given; replanning (e.g. a detour requested on an input) would live here.
    """

    def __init__(self, *, path: NominalPath) -> None:
        """Declares the path state and the ``path`` output.

        Args:
            path: the path in a default Context.

        Raises:
            ValueError: if path is not a NominalPath.
        """
        super().__init__()
        _check_path(path)
        self._path_index = self.DeclareAbstractState(AbstractValue.Make(path))
        self.DeclareAbstractOutputPort(
            "path", lambda: AbstractValue.Make(path), self._CalcPath, {self.xa_ticket()}
        )

    def set_path(self, context: Context, path: NominalPath) -> None:
        """Makes path the one on the ``path`` output in this system's context.

        Args:
            context: this system's context (e.g. from GetMyMutableContextFromRoot).
            path: the new path.

        Raises:
            ValueError: if path is not a NominalPath.
        """
        _check_path(path)
        context.get_mutable_abstract_state(self._path_index).set_value(path)

    def get_path(self, context: Context) -> NominalPath:
        """Returns the path on the ``path`` output in this system's context."""
        return context.get_abstract_state(self._path_index).get_value()

    def _CalcPath(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.get_path(context))


def _check_path(path: object) -> None:
    if not isinstance(path, NominalPath):
        raise ValueError(f"path={path!r} must be a NominalPath")
