"""`wmr bench` writes its NMPC and C-variant figures as tables (timings are never asserted)."""

from wmr_symbolic.studies.bench import markdown


def test_markdown_tables_of_nmpc_modes_and_c_variants():
    mode = {"build_s": 1.0, "first_s": 0.05, "step_median_s": 0.0338, "step_p95_s": 0.0364,
            "iterations_mean": 4.0, "closed_loop_cost": 4.5959, "failed_steps": 0,
            "speedup_vs_ipopt": 1.0}
    rti = dict(mode, step_median_s=0.000394, step_p95_s=0.000511, iterations_mean=1.0,
               speedup_vs_ipopt=85.8)
    row = {"ns_median": 51.5, "ns_min": 50.6, "instructions": 372, "c_statements": 350}
    res = {"nmpc": {"J_star": 4.5959, "rhc_exact_ipopt": mode, "rhc_rti_compiled": rti,
                    "rhc_exact_fatrop": {"error": "fatrop failed"}},
           "codegen_options": {"rows": {"rewritten, -O2 (default)": row}, "checksums_equal": True,
                               "n_calls": 10, "rounds": 1}}
    md = markdown(res)
    assert "| exact_ipopt | 33.8 | 36.4 | 1 | 4 | 1 | 4.5959 |" in md
    assert "| rti_compiled | 0.394 | 0.511 | 85.8 | 1 | 1 | 4.5959 |" in md
    assert "| exact_fatrop | fatrop failed |" in md
    assert "| rewritten, -O2 (default) | 51.5 | 50.6 | 372 | 350 |" in md
    assert "rows.rewritten" not in md          # not also dumped as key/value rows
    assert "| J_star | 4.596 |" in md            # the rest of a section stays listed


def test_markdown_states_the_compiled_and_the_virtual_machine_j_star():
    nmpc = {"J_star": 4.595906853541121, "J_star_vm": 4.595906853541120, "J_star_intervals": 300,
            "J_star_iterations": 5, "J_star_solve_time_s": 0.18, "J_star_build_time_s": 5.5,
            "J_star_vm_solve_time_s": 1.26, "J_star_vm_build_time_s": 0.16}
    md = markdown({"nmpc": nmpc})
    assert ("J* (300 intervals, IPOPT, 5 iterations): compiled interval 0.18 s per solve (built "
            "in 5.5 s, compilation included), virtual machine 1.26 s (built in 0.16 s): 7x; "
            "J* 4.59590685354 and 4.59590685354.") in md
