"""Example 5: compile a small C program against the generated controller and check it.

``generated/wmr.c`` / ``wmr.h`` are what ``wmr codegen`` writes (C99, no allocation, ``wmr_``
prefix).  This script compiles ``examples/c/policy_demo.c`` with them under the strict flags,
feeds it a few measurements and compares its torques with the in-memory CasADi function the C
code was generated from.

Run: ``python examples/call_generated_c.py [BUILD_DIR]`` (needs a C compiler ``cc``)
"""

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from wmr_symbolic.studies.c_export import build_functions

ROOT = Path(__file__).resolve().parent.parent
FLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2"]


def main(build_dir: Path) -> None:
    exe = build_dir / "policy_demo"
    subprocess.run(["cc", *FLAGS, "-I", str(ROOT / "generated"),
                    str(ROOT / "examples" / "c" / "policy_demo.c"),
                    str(ROOT / "generated" / "wmr.c"), "-lm", "-o", str(exe)], check=True)

    rng = np.random.default_rng(1)
    W0 = np.array([10.0, 0, 0, 0, 10.0, 0, 0, 1.0, 0, 1.0])         # critic weights
    rows = []
    for k in range(5):                                                # a robot near a line
        meas = np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2, 3),
                     rng.uniform(-3, 3, 2)]
        ref = np.r_[0.1 * k, 0.0, 0.5, 0.0, 0.0, 0.0]
        rows.append(np.r_[meas, ref, W0, 0.0, 0.0, 0.1 * k])
    text = "\n".join(" ".join(f"{v:.17g}" for v in r) for r in rows) + "\n"
    out = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    c_res = np.array([[float(v) for v in line.split()] for line in out.stdout.splitlines()])

    # the function the C code came from (the paper preset's; generated/wmr.c also holds the
    # learned and designed presets' functions, not needed here)
    step = build_functions(variants={})["wmr_controller_step"]
    py_res = np.array([np.r_[np.array(o[0]).ravel(), np.array(o[5]).ravel()] for o in
                       (step(r[:8], r[8:14], r[14:24], r[24:26], r[26]) for r in rows)])
    print("tau from C [N m]:\n", np.array2string(c_res[:, :2], precision=6))
    print(f"largest difference C vs Python: {np.abs(c_res - py_res).max():.1e}")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as d:
            main(Path(d))
