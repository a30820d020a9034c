"""Example 2: simulate a built-in scenario and plot it with the result object.

:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` compiles the ADP + observer closed loop
(one RK4 step, folded over time) and returns a
:class:`~wmr_symbolic.robot.results.SimulationResult`: arrays, metrics, plots, save and load.

Run: ``python examples/simulate_scenario.py [OUT_DIR]`` (default ``example_output/``)
"""

import sys
from dataclasses import replace
from pathlib import Path

from wmr_symbolic.robot.closedloop import WMRClosedLoop
from wmr_symbolic.robot.results import SimulationResult
from wmr_symbolic.robot.scenarios import BUILTIN


def main(out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = replace(BUILTIN["circle_disturbed"], t_final=10.0)   # slip + tau_d, 10 s
    result = WMRClosedLoop(cfg).simulate()
    if result.status != "ok":                          # e.g. singular_kappa, torque_bound
        raise SystemExit(f"run failed: {result.metrics['failure']}")
    m = result.metrics
    print(f"{cfg.name}: status {result.status}, 2 cm convergence at {m['convergence_time']} s, "
          f"final error {m['final_error']:.2e} m, peak torque {m['peak_torque']:.3g} N m")

    fig = result.plot_position_errors()
    fig.savefig(out_dir / "position_errors.png", dpi=80)
    result.save(out_dir / "run")                       # run.npz + run.json
    again = SimulationResult.load(out_dir / "run")
    print(f"saved and reloaded: {len(again.t)} samples, status {again.status}; "
          f"figure {out_dir / 'position_errors.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("example_output"))
