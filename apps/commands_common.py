"""What every command shares: the scenario from the command line."""

from __future__ import annotations

from barrierless.scenario_loading import load_scenario


def load_scenario_args(args):
    """The scenario of the command line's --scenario and --scenario_text."""
    return load_scenario(args.scenario, scenario_text=args.scenario_text)
