"""The simulated city's scenario and sensor options, shared by ``busride demo`` and ``busride fleet``."""

from __future__ import annotations

import argparse

from busride.core.errors import UserError

SCENARIOS = ("default", "realistic")   # = busride.edge.sim.scenario.SCENARIOS (kept import-free here)


def add_scenario_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument("--scenario", choices=SCENARIOS, default="default",
                   help="simulated city: 'default' (every bus the paper's quarter-bus, waviness 2, exact sensors) "
                        "or 'realistic' (each bus its own half-bus within ±5 %%, waviness 1.8–3.0 per section, "
                        "more rough sections, wandering speed, sensor gains ±10 %% and one bus drifting +30 %% "
                        "halfway; docs/simulator.md)")
    p.add_argument("--sensor-gain-spread", type=float, default=None, metavar="F",
                   help="each bus's sensor gain uniform within 1 ± F, seeded (default 0; 0.10 with --scenario realistic)")
    p.add_argument("--drift", action="append", default=None, metavar="BUS@T:±P%",
                   help="a step in bus BUS's sensor gain at T seconds from the start, e.g. bus003@600:+30%% "
                        "(repeatable, one per bus; 'none' = no drifting bus, overriding the realistic scenario's)")
    p.add_argument("--fault", action="append", default=None, metavar="BUS:KIND@VALUE",
                   help="inject a sensor fault into bus BUS: clip@A (full scale ±A m/s²), resonance@F (a loose mount "
                        "resonating at F Hz), jitter@PCT (chunk times off by PCT %% of a chunk, RMS), dropout@PCT "
                        "(PCT %% of chunks lost); repeatable, one of each kind per bus (docs/simulator.md)")


def scenario_args(args: argparse.Namespace, n_buses: int, duration_s: float, prefix: str = "bus") -> dict:
    """``apply_scenario`` keyword arguments from the options, checked (UserError) before heavy imports."""
    from busride.edge.sim.sensor import check_drifts, check_gain_spread, parse_drift

    try:
        if args.sensor_gain_spread is not None:
            check_gain_spread(args.sensor_gain_spread)
        drifts = None
        if args.drift is not None:
            texts = [t for t in args.drift if t.strip().lower() != "none"]
            if len(texts) < len(args.drift) and texts:
                raise ValueError("--drift none cannot be combined with other --drift options")
            drifts = tuple(parse_drift(t) for t in texts)
            check_drifts(drifts, [f"{prefix}{i:03d}" for i in range(n_buses)], duration_s)
        faults = None
        if getattr(args, "fault", None):
            from busride.edge.sim.faults import check_faults, parse_fault

            faults = tuple(parse_fault(t) for t in args.fault)
            check_faults(faults, [f"{prefix}{i:03d}" for i in range(n_buses)], float(getattr(args, "rate", 750.0)))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return {"scenario": args.scenario, "sensor_gain_spread": args.sensor_gain_spread, "drifts": drifts, "faults": faults}
