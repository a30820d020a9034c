"""Example 4: the ADP controller's cost against LQR and the optimum J* on one scenario.

Every controller is scored on the same problem: the nominal plant under exact compensation of
its known part, cost ``int_0^T x'Qx + u_r'R u_r dt + x(T)'P x(T)`` with the LQR ``P``
(:mod:`wmr_symbolic.studies.benchmark_problem`).  ``J*`` is its optimum (IPOPT, multiple
shooting), so no closed loop can cost less, up to the discretisation gap of ``J*``.
:func:`~wmr_symbolic.studies.compare_run.run_compare` returns a
:class:`~wmr_symbolic.studies.compare_result.CompareResult` that can be saved, loaded and written as
the Markdown report of ``wmr compare``.

Run: ``python examples/compare_adp_lqr.py [OUT_DIR]`` (writes OUT_DIR/compare.md if given)
"""

import sys

from wmr_symbolic.studies.compare_run import run_compare
from wmr_symbolic.studies.compare_settings import CompareSettings, ProblemSettings, StudyGrid
from wmr_symbolic.studies.compare_report import write_compare


def main(out_dir=None) -> None:
    # the scenario's own initial pose only, no receding-horizon NMPC, no value-function slices;
    # two J* solves (T and 2T) take less in CasADi's virtual machine than compiling the interval
    settings = CompareSettings(grid=StudyGrid(extra_poses=(), slice_points=0, hjb_samples=100),
                               problem=ProblemSettings(gap_check=False, compile_j_star=False))
    result = run_compare(scenarios=["line_nominal"], settings=settings, with_rhc=False)
    entry = result.report["scenarios"]["line_nominal"]["initial_states"][0]
    costs = entry["costs"]
    print(f"line_nominal from pose {entry['pose0']}:")
    for name in ("J_star", "J_LQR", "J_ADP", "J_ADP_frozen"):
        label = "J*" if name == "J_star" else name
        print(f"  {label} = {costs[name]:.6g}")
    print(f"ratio ADP / J* = {costs['J_ADP'] / costs['J_star']:.4f}  "
          f"(LQR: {costs['J_LQR'] / costs['J_star']:.4f})")
    if out_dir is not None:
        write_compare(out_dir=out_dir, result=result, command="python examples/compare_adp_lqr.py")
        print(f"report: {out_dir}/compare.md")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
