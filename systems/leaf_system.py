"""The base of the project's Python LeafSystems: pydrake's LeafSystem, minus a per-update cost.

Drake's Simulator asks every system for its witness functions each time it has applied an
unrestricted update (an update can change which witnesses are active). For a LeafSystem written
in Python that ask goes through pybind11's trampoline, which looks for a Python override of the
C++ virtual ``DoGetWitnessFunctions``: pydrake binds no attribute of that name, so the lookup
walks the class's MRO and raises and clears an AttributeError, again at every ask (pybind11
caches only overrides it has found to be C++). In a verification trial of the default cell
(unrestricted updates at 125 Hz from the trajectory source and 30 Hz from the world tracker,
about eight Python systems) that was 8.2 % of the trial's instructions
(``benchmarks/trial_instructions.py``).

:class:`WitnessFreeLeafSystem` names a C++ function under that attribute. pybind11 then takes
the virtual as not overridden in Python, caches that for the class and calls the C++ base
(which declares no witness function): the function under the name is never called. A subclass
that has witness functions overrides ``DoGetWitnessFunctions`` in Python as usual; its method
is found first and called (tests/test_leaf_system.py).

drake >= 1.58 binds C++ with nanobind instead of pybind11 (its wheels for Python >= 3.12):
there the trampoline calls whatever Python attribute has the name, so the C++ function under it
would call itself back (a stack overflow, a segmentation fault). The class then names nothing,
and a Python subclass's override works as before.
"""

from __future__ import annotations

from pydrake.systems.framework import LeafSystem

# pybind11's classes have this metaclass; nanobind's have nanobind.nb_type.
PYBIND11_BINDINGS = type(LeafSystem).__name__ == "pybind11_type"


class WitnessFreeLeafSystem(LeafSystem):
    """A pydrake LeafSystem declaring no witness functions, asked for them at C++ cost.

    Subclass it as you would LeafSystem (every LeafSystem of this package does; a test checks).
    """

    if PYBIND11_BINDINGS:
        # Any C++ (pybind11) function marks the virtual as not overridden (module docstring);
        # this one is never called in its place.
        DoGetWitnessFunctions = LeafSystem.GetWitnessFunctions
