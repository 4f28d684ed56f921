"""The cell's architecture as a Graphviz picture drawn from the built Diagram's own ports.

:func:`architecture_dot` reads the port names of a built cell's station and safety controller
and the connections between them, the judge and the loggers, and writes them as Graphviz
``dot`` text: one box per part with its input and output ports, one edge per connection. The
README's figure (``docs/architecture.png``) is rendered from it by
``barrierless architecture``; a test keeps the committed ``docs/architecture.dot`` equal to
what the current code builds, so the picture cannot drift from the Diagram.
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram


def _ports(system, kind: str) -> list[str]:
    count = system.num_input_ports() if kind == "in" else system.num_output_ports()
    get = system.get_input_port if kind == "in" else system.get_output_port
    return [get(i).get_name() for i in range(count)]


def _record(ports: list[str], prefix: str) -> str:
    return "|".join(f"<{prefix}{k}> {name}" for k, name in enumerate(ports)) or " "


def _node(name: str, title: str, inputs: list[str], outputs: list[str], colour: str) -> str:
    label = f"{{{{{_record(inputs, 'i')}}}|{title}|{{{_record(outputs, 'o')}}}}}"
    return f'  {name} [shape=record, style=filled, fillcolor="{colour}", label="{label}"];'


def _subsystems(diagram: Diagram) -> str:
    return "\\n".join(sorted(s.get_name() for s in diagram.GetSystems()))


def architecture_dot(cell) -> str:
    """Graphviz text of a built cell (a :class:`barrierless.diagrams.cell.CellDiagram`).

    Args:
        cell: the built cell.

    Returns:
        ``dot`` text: station, safety controller and judge with their ports; simulation-only
        station outputs drawn dashed.
    """
    station, controller = cell.station, cell.controller
    s_in, s_out = _ports(station, "in"), _ports(station, "out")
    c_in, c_out = _ports(controller, "in"), _ports(controller, "out")
    lines = [
        "digraph barrierless_cell {",
        "  rankdir=LR;",
        '  node [fontname="Helvetica", fontsize=10];',
        '  edge [fontname="Helvetica", fontsize=8];',
        _node(
            "station",
            f"station\\n(hardware seam)\\n\\n{_subsystems(station)}",
            s_in,
            s_out,
            "#dbe9f6",
        ),
        _node(
            "safety_controller",
            f"safety controller\\n(what a real cell runs)\\n\\n{_subsystems(controller)}",
            c_in,
            c_out,
            "#e3f2d9",
        ),
        _node(
            "judge",
            "judge and loggers\\n(simulation only)\\n\\nseparation_monitor\\nlog_*",
            ["query_object", "operators.true_states", "ssm.*", "ur3.*"],
            ["separation"],
            "#f6e0d6",
        ),
    ]
    for k, name in enumerate(s_in):
        lines.append(f"  safety_controller:o{c_out.index(name)} -> station:i{k};")
    for k, name in enumerate(c_in):
        if name in s_out:
            lines.append(f"  station:o{s_out.index(name)} -> safety_controller:i{k};")
        else:  # the ground-truth stand-in for perception
            source = s_out.index("operators.true_states")
            lines.append(
                f'  station:o{source} -> safety_controller:i{k} [style=dashed, color="#b05030"];'
            )
    for name in ("query_object", "operators.true_states"):
        lines.append(
            f"  station:o{s_out.index(name)} -> judge:i{['query_object', 'operators.true_states'].index(name)}"
            ' [style=dashed, color="#b05030"];'
        )
    lines.append('  safety_controller -> judge:i2 [style=dotted, label="monitoring"];')
    lines.append('  station -> judge:i3 [style=dotted, label="measured"];')
    lines.append("}")
    return "\n".join(lines) + "\n"
