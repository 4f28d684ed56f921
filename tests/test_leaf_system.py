"""WitnessFreeLeafSystem: every system of the package uses it, and witnesses still work."""

import importlib
import importlib.metadata
import pkgutil

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem, UnrestrictedUpdateEvent, WitnessFunctionDirection

import barrierless
from barrierless.systems.leaf_system import PYBIND11_BINDINGS, WitnessFreeLeafSystem

_FOLDERS = ("systems", "diagrams", "verification", "learning", "apps")


def _subclasses(cls):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def _import_everything():
    for folder in _FOLDERS:
        package = importlib.import_module(f"barrierless.{folder}")
        for module in pkgutil.walk_packages(package.__path__, f"{package.__name__}."):
            if not module.name.endswith(".__main__"):  # the CLI's entry point runs on import
                importlib.import_module(module.name)


def test_every_leaf_system_of_the_package_is_witness_free():
    _import_everything()
    ours = {c for c in _subclasses(LeafSystem) if c.__module__.startswith(barrierless.__name__)}
    assert len(ours) >= 25  # the walk found the package's systems
    plain = sorted(
        f"{c.__module__}.{c.__qualname__}"
        for c in ours
        if c is not WitnessFreeLeafSystem and not issubclass(c, WitnessFreeLeafSystem)
    )
    assert not plain, f"derive these from WitnessFreeLeafSystem: {plain}"


def test_the_trick_is_on_exactly_with_pybind11_bindings():
    # The pinned drakes: 1.51.1 (Python 3.11) binds with pybind11, 1.58.0 (>= 3.12) with
    # nanobind; on the first the trick must not silently fall away (its 8 % a trial).
    expected = {"1.51.1": True, "1.58.0": False}.get(importlib.metadata.version("drake"))
    if expected is not None:
        assert PYBIND11_BINDINGS is expected
    assert ("DoGetWitnessFunctions" in WitnessFreeLeafSystem.__dict__) is PYBIND11_BINDINGS


class _Counter(WitnessFreeLeafSystem):
    """x := x + 1 by an unrestricted update every 0.1 s (the updates that make the Simulator
    ask for witness functions again)."""

    def __init__(self):
        super().__init__()
        self.index = self.DeclareAbstractState(AbstractValue.Make(0))
        self.DeclarePeriodicUnrestrictedUpdateEvent(0.1, 0.0, self._Update)

    def _Update(self, context, state):
        value = context.get_abstract_state(self.index).get_value()
        state.get_mutable_abstract_state(self.index).set_value(value + 1)


class _Crossing(_Counter):
    """A witness on t - 0.25 that records the time it triggers (a subclass's own witness)."""

    def __init__(self):
        super().__init__()
        self.triggered = []
        self.witness = self.MakeWitnessFunction(
            "t past 0.25",
            WitnessFunctionDirection.kPositiveThenNonPositive,
            lambda context: 0.25 - context.get_time(),
            UnrestrictedUpdateEvent(
                lambda context, event, state: self.triggered.append(context.get_time())
            ),
        )
        self.DeclareContinuousState(1)  # witnesses are checked while integrating

    def DoGetWitnessFunctions(self, context):
        return [self.witness]

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetFromVector([1.0])


def test_a_witness_free_system_declares_none_and_runs():
    system = _Counter()
    context = system.CreateDefaultContext()
    assert system.GetWitnessFunctions(context) == []
    simulator = Simulator(system, context)
    simulator.AdvanceTo(1.0)
    # The updates at t = 0, 0.1, ..., 0.9 (the one at 1.0 opens the next step).
    assert context.get_abstract_state(system.index).get_value() == 10


def test_a_subclass_with_its_own_witness_still_triggers_it():
    system = _Crossing()
    context = system.CreateDefaultContext()
    assert len(system.GetWitnessFunctions(context)) == 1
    simulator = Simulator(system, context)
    integrator = simulator.get_mutable_integrator()
    integrator.set_fixed_step_mode(True)
    integrator.set_maximum_step_size(0.01)
    simulator.AdvanceTo(0.5)
    assert len(system.triggered) == 1
    assert system.triggered[0] == pytest.approx(0.25, abs=1e-6)
    assert np.isclose(context.get_continuous_state_vector()[0], 0.5)
