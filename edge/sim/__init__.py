"""The simulated bus and fleet (docs/simulator.md). Import submodules directly (kept light: the CLI imports this package)."""
