"""Simulation scenarios: ``default`` (today's city, unchanged) and ``realistic`` (issues 14 and 15).

``realistic`` makes the simulated city harder in the ways real cities are, and keeps the seat
signal and its truth independent of the pipeline's own model code:

* every bus its own half-bus (``halfbus.py``): each parameter within ±5 % of nominal, seeded;
* waviness per road section uniform in 1.8–3.0 (ISO 8608 assumes 2), 15 % rougher (C–D) sections
  instead of 10 %, the existing potholes and patches;
* a cruise that wanders ±8 % along the road (speed varies within a pass), on top of stops,
  lights, crawling and braking;
* the truth BRI weighted by the standard's table (``wk_table.py``), not the pipeline's filter;
* sensor gains spread ±10 % and one drifting bus (+30 % halfway through the run), unless the
  caller gives its own spread or drifts (an empty tuple of drifts = no drifting bus).
"""

from __future__ import annotations

from dataclasses import replace

from busride.edge.sim.fleet import SimParams
from busride.edge.sim.rng import rng_for
from busride.edge.sim.sensor import Drift

SCENARIOS = ("default", "realistic")
REALISTIC_BUS_SPREAD = 0.05
REALISTIC_GAIN_SPREAD = 0.10
REALISTIC_DRIFT_FACTOR = 1.30
REALISTIC_WAVINESS = (1.8, 3.0)
REALISTIC_ROUGH_FRACTION = 0.15
REALISTIC_WANDER = 0.08


def default_drift(params: SimParams) -> Drift:
    """The realistic scenario's drifting bus: one of the fleet (seeded), +30 % at half the run."""
    i = int(rng_for(params.seed, "drift-bus").integers(params.n_buses))
    return Drift(params.all_bus_ids()[i], params.duration_s / 2.0, REALISTIC_DRIFT_FACTOR)


def apply_scenario(params: SimParams, scenario: str = "default", *, sensor_gain_spread: float | None = None,
                   drifts: tuple[Drift, ...] | None = None, faults: tuple | None = None) -> SimParams:
    """``params`` with the scenario's settings; an explicit spread / drifts override its defaults."""
    if scenario not in SCENARIOS:
        raise ValueError(f"--scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    if scenario == "realistic":
        params = replace(params, scenario="realistic", seat_model="half-bus", truth_weighting="wk-table",
                         bus_param_spread=REALISTIC_BUS_SPREAD,
                         road=replace(params.road, waviness_range=REALISTIC_WAVINESS,
                                      rough_fraction=REALISTIC_ROUGH_FRACTION),
                         speed=replace(params.speed, wander_fraction=REALISTIC_WANDER),
                         sensor_gain_spread=REALISTIC_GAIN_SPREAD, drifts=(default_drift(params),))
    if sensor_gain_spread is not None:
        params = replace(params, sensor_gain_spread=float(sensor_gain_spread))
    if drifts is not None:
        params = replace(params, drifts=tuple(drifts))
    if faults:   # injected sensor faults (edge/sim/faults.py), in any scenario
        params = replace(params, faults=tuple(faults))
    return params
