"""Run the cell of a scenario and return its logs (no judgement here: see verification.metrics)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from barrierless.diagrams.cell import CellDiagram, build_cell
from barrierless.diagrams.station import PLANT_POSITIONS
from barrierless.scenario import Scenario
from barrierless.ssm import SsmResult
from barrierless.systems.operators import STATE_SIZE


@dataclasses.dataclass
class SimulationLog:
    """Everything a run recorded, sampled every ``scenario.rates.log_period``.

    A signal the cell was built not to log (``build_cell(logged_signals=...)``: a verification
    cell logs what the judgement reads, ``judgement.JUDGED_SIGNALS``) is None here.

    Attributes:
        scenario: the scenario that ran.
        ssm: its zone boundaries.
        times: sample times (T,), s.
        operator_states: ground truth (T, N, 4): x, y, height, present.
        seen_states: what the safety function saw (T, S, 4) per slot; with ground-truth
            perception slot i is operator i, with rendered perception slots follow tracks.
        zones: zone per slot as the safety function saw it (T, S).
        distances: horizontal base distance per slot as the safety function saw it (T, S).
        closest: [distance, zone, index] of the closest operator (T, 3).
        speed_scale: commanded speed scale (T,).
        protective_stop: 1 while a category-2 stop was requested (T,).
        path_speed: the trajectory source's actual path speed (T,).
        arm_q: measured UR3 joint positions (T, 6), rad.
        arm_v: measured UR3 joint velocities (T, 6), rad/s.
        arm_q_commanded: commanded UR3 joint positions (T, 6), rad.
        separation: least operator-robot signed distance at each sample (T,), m.
        plant_positions: every plant joint position (T, nq), the plant's order (the station's
            simulation-only ``plant.positions``: what poses the robot's geometry).
        final_plant_positions: the same at the end of the run (nq,) (a run that ends between
            two samples has moved on since the last).
        min_separation: least separation over the run at the controller rate, m (inf from a
            cell without a monitor).
        stop_count: number of category-2 stops requested.
        restart_count: number of stops released (see ``scenario.stops``).
        chatter_count: stops that began within ``stops.chatter_window`` of a restart.
        loop_duration_s: the routine's loop at full speed (one pick-and-place cycle), s.
        operator_names: names of the operators.
        arm_velocity_limits: UR3 joint velocity limits, rad/s.
        p_WBase_xy: horizontal position of the robot base in the world, m.
        scenario_name: the scenario's file stem (or a label given by the caller).
        simulated_s: simulated time reached (less than the duration if interrupted), s.
        wall_s: wall-clock time of the simulation loop (build excluded), s.
        interrupted: True when the run was stopped early (Ctrl-C).
    """

    scenario: Scenario
    ssm: SsmResult
    times: np.ndarray
    operator_states: np.ndarray | None
    seen_states: np.ndarray | None
    zones: np.ndarray | None
    distances: np.ndarray | None
    closest: np.ndarray | None
    speed_scale: np.ndarray | None
    protective_stop: np.ndarray | None
    path_speed: np.ndarray | None
    arm_q: np.ndarray | None
    arm_v: np.ndarray | None
    arm_q_commanded: np.ndarray | None
    separation: np.ndarray | None
    min_separation: float
    stop_count: int
    operator_names: list[str]
    arm_velocity_limits: np.ndarray
    p_WBase_xy: np.ndarray
    simulated_s: float
    wall_s: float
    interrupted: bool = False
    scenario_name: str = ""
    plant_positions: np.ndarray | None = None
    final_plant_positions: np.ndarray | None = None
    restart_count: int = 0
    chatter_count: int = 0
    loop_duration_s: float = float("nan")

    def arrays(self) -> dict[str, np.ndarray]:
        """The sampled arrays by name (for saving with numpy.savez)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), np.ndarray)
        }


def _collect(
    cell: CellDiagram,
    context,
    scenario: Scenario,
    simulated_s: float,
    wall_s: float,
    interrupted: bool,
) -> SimulationLog:
    logs = {name: logger.FindLog(context) for name, logger in cell.loggers.items()}
    # Copies: the sinks reuse their storage in the next trial on the same Context. Every
    # logger samples at the same period, so any of them gives the times.
    times = np.array(next(iter(logs.values())).sample_times())
    n = cell.operators.num_operators
    if interrupted:
        # Stopped between two loggers' publications of one instant: the samples every logger
        # has.
        times = times[: min(log.num_samples() for log in logs.values())]
    T = len(times)

    def data(name: str, select=None) -> np.ndarray | None:
        """Logger ``name``'s samples (T, size), through ``select``; None if not logged."""
        if name not in logs:
            return None
        values = np.array(logs[name].data().T)
        if interrupted:
            values = values[:T]
        if values.shape[0] != T:
            raise RuntimeError(f"log {name} has {values.shape[0]} samples, expected {T}")
        return values if select is None else select(values)

    def first(values: np.ndarray) -> np.ndarray:
        return values[:, 0]

    # Without a monitor (judged after the run) the least separation is not known here.
    final_separation = (
        cell.monitor.GetMyContextFromRoot(context).get_discrete_state(0).value()
        if cell.monitor is not None
        else np.full(3, np.inf)
    )
    supervisor_context = cell.supervisor.GetMyContextFromRoot(context)
    supervisor_state = supervisor_context.get_discrete_state(0).value()
    planner_context = cell.planner.GetMyContextFromRoot(context)
    return SimulationLog(
        scenario=scenario,
        ssm=cell.ssm,
        times=times,
        operator_states=data("operator_states", lambda v: v.reshape(T, n, STATE_SIZE)),
        seen_states=data("seen_states", lambda v: v.reshape(T, -1, STATE_SIZE)),
        zones=data("zones", lambda v: v.reshape(T, -1)),
        distances=data("distances", lambda v: v.reshape(T, -1)),
        closest=data("closest"),
        speed_scale=data("speed_scale", first),
        protective_stop=data("protective_stop", first),
        path_speed=data("path_speed", first),
        arm_q=data("arm_state", lambda v: v[:, :6]),
        arm_v=data("arm_state", lambda v: v[:, 6:]),
        arm_q_commanded=data("arm_position_commanded"),
        separation=data("separation", first),
        plant_positions=data("plant_positions"),
        final_plant_positions=np.array(
            cell.station.GetOutputPort(PLANT_POSITIONS)
            .Eval(cell.station.GetMyContextFromRoot(context))
            .copy()
        ),
        min_separation=float(final_separation[1]),
        stop_count=int(round(supervisor_state[2])),
        restart_count=int(round(supervisor_state[4])),
        loop_duration_s=float(cell.planner.get_path(planner_context).duration),
        chatter_count=int(round(supervisor_state[5])),
        operator_names=[op.name for op in scenario.operators],
        arm_velocity_limits=cell.arm_velocity_limits,
        p_WBase_xy=cell.p_WBase[:2].copy(),
        simulated_s=simulated_s,
        wall_s=wall_s,
        interrupted=interrupted,
    )


def simulate(
    *,
    scenario: Scenario,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    progress: bool = False,
    chunk_s: float = 0.25,
    prebuild_callback=None,
    operator_bodies=None,
    depth_errors=None,
    partial_on_interrupt: bool = False,
) -> SimulationLog:
    """Builds the cell of `scenario` and simulates it.

    Ctrl-C raises KeyboardInterrupt; with ``partial_on_interrupt`` it stops the run early
    instead, and the log then covers the time simulated so far and says ``interrupted=True``.

    Args:
        scenario: the scenario.
        duration: simulated time, s; None takes ``scenario.duration``.
        meshcat: when given, the run is drawn and recorded there (see ``replay.html``).
        progress: show a progress bar on stderr.
        chunk_s: simulated seconds between progress updates.
        prebuild_callback: passed to :func:`build_cell` (add probes or other systems).
        operator_bodies: passed to :func:`build_cell`: what the cameras see of the operators
            (None: the cylinder and sphere).
        depth_errors: passed to :func:`build_cell`: the cameras' depth error model (None: the
            scenario's ``depth_noise``).

    Returns:
        The run's logs.
    """
    cell = build_cell(
        scenario,
        meshcat=meshcat,
        prebuild_callback=prebuild_callback,
        operator_bodies=operator_bodies,
        depth_errors=depth_errors,
    )
    return TrialRunner(cell).run(
        duration=duration,
        meshcat=meshcat,
        progress=progress,
        chunk_s=chunk_s,
        partial_on_interrupt=partial_on_interrupt,
    )


class TrialRunner:
    """Runs trial after trial on one built cell, resetting its Context in between.

    Building a cell plans the routine (inverse kinematics, toppra) and sets up the geometry;
    a trial only resets the Context (:meth:`CellDiagram.set_trial`), so Monte-Carlo trials
    cost their simulation alone.
    """

    def __init__(self, cell: CellDiagram):
        """
        Args:
            cell: the built cell (see :func:`build_cell`; give it ``max_operators`` slots for
                trials with more operators than its scenario).
        """
        self.cell = cell
        self.simulator = Simulator(cell.diagram)
        self.simulator.set_target_realtime_rate(0.0)

    def run(
        self,
        *,
        operators=None,
        seed: int | None = None,
        duration: float | None = None,
        meshcat: Meshcat | None = None,
        progress: bool = False,
        chunk_s: float = 0.25,
        partial_on_interrupt: bool = False,
    ) -> SimulationLog:
        """Runs one trial from time 0.

        Args:
            operators: who walks (scenario Operator entries); None keeps the scenario's.
            seed: the depth-noise seed; None keeps the scenario's.
            duration: simulated time, s; None takes the scenario's.
            meshcat: when given (the one the cell was built with), the run is recorded there.
            progress: show a progress bar on stderr.
            chunk_s: simulated seconds between progress updates.
            partial_on_interrupt: on Ctrl-C (KeyboardInterrupt) return the log of the time
                simulated so far, marked ``interrupted`` (what ``barrierless simulate``
                reports); False (default): the interrupt propagates, so that no caller takes a
                cut-short trial for a finished one.

        Returns:
            The trial's logs; their ``scenario`` holds this trial's operators and seed.

        Raises:
            KeyboardInterrupt: interrupted, unless ``partial_on_interrupt``.
        """
        cell = self.cell
        scenario = cell.scenario
        if operators is not None:
            scenario = dataclasses.replace(scenario, operators=list(operators))
        if seed is not None:
            scenario = dataclasses.replace(scenario, random_seed=int(seed))
        duration = scenario.duration if duration is None else float(duration)
        if not duration > 0:
            raise ValueError(f"duration={duration!r} must be > 0")
        simulator = self.simulator
        context = simulator.get_mutable_context()
        cell.set_trial(context, operators=operators, seed=seed)
        simulator.Initialize()
        cell.open_judge_broad_phase(context)
        if meshcat is not None:
            meshcat.StartRecording(
                frames_per_second=1.0 / scenario.rates.visualization_period,
                set_visualizations_while_recording=False,
            )
        bar = None
        if progress:
            bar = tqdm(
                total=duration,
                unit="sim-s",
                desc="simulate",
                bar_format=(
                    "{l_bar}{bar}| {n:.2f}/{total:.2f} sim-s [{elapsed}<{remaining}, {rate_fmt}]"
                ),
            )
        interrupted = False
        start = time.perf_counter()
        try:
            t = 0.0
            while t < duration - 1e-12:
                t = min(duration, t + chunk_s)
                simulator.AdvanceTo(t)
                if bar is not None:
                    bar.n = t
                    bar.refresh()
        except KeyboardInterrupt:
            if not partial_on_interrupt:
                if bar is not None:
                    bar.close()
                raise
            interrupted = True
        wall = time.perf_counter() - start
        if bar is not None:
            bar.close()
        if meshcat is not None:
            meshcat.StopRecording()
            meshcat.PublishRecording()
        return _collect(cell, context, scenario, context.get_time(), wall, interrupted)
