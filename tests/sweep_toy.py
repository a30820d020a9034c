"""A cheap toy run function for testing the sweep engine :mod:`wmr_symbolic.engines.sweep` (importable
by Dask workers).

:func:`toy_run` computes closed-form "metrics" from ``x`` and ``y`` and can be told to fail in
several ways.  If ``calls_dir`` is set, every completed call writes a marker file
``<inputs-hash>.<uuid>.call`` there, so tests can count how often each run was executed, and a
file ``STOP_AFTER`` holding an integer k makes the call raise :class:`KeyboardInterrupt` once k
markers exist (a simulated Ctrl-C).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import uuid
from pathlib import Path

from wmr_symbolic.core.errors import NumericalFailure

#: Allowed sweep keys of the toy: name -> (type, description).
TOY_KEYS = {
    "x": (float, "first toy coordinate"),
    "y": (float, "second toy coordinate"),
    "n": (int, "toy integer level"),
    "mode": (str, "behaviour: ok, raise, numerical, status, nonfinite, bad_output, slow"),
    "flag": (bool, "toy boolean"),
    "calls_dir": (str, "folder receiving one marker file per completed call ('' = none)"),
}


def inputs_digest(inputs: dict) -> str:
    """Short hash of a run's inputs (names its marker files)."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def toy_run(inputs: dict) -> dict:
    """Toy run function: ``cost = x^2 + y``, ``t_conv = |x| + 1 + n``; see the module docstring.

    Parameters
    ----------
    inputs : dict
        Keys of :data:`TOY_KEYS` (all optional).

    Returns
    -------
    dict
        ``cost``, ``t_conv``, ``label`` and, for ``mode = "status"``, a non-ok status.
    """
    x = float(inputs.get("x", 0.0))
    y = float(inputs.get("y", 0.0))
    n = int(inputs.get("n", 0))
    mode = inputs.get("mode", "ok")
    calls_dir = inputs.get("calls_dir", "")
    if calls_dir:
        stop = Path(calls_dir) / "STOP_AFTER"
        if stop.exists() and len(list(Path(calls_dir).glob("*.call"))) >= int(stop.read_text()):
            raise KeyboardInterrupt("toy interruption")
    if mode == "raise" or (mode == "raise_pos" and x > 0):
        raise ValueError(f"toy failure at x = {x}")
    if mode == "slow":
        time.sleep(0.15)
    if mode == "numerical":
        raise NumericalFailure("non_finite_state", "toy divergence", time=1.5, where="toy")
    out = {"cost": x * x + y, "t_conv": abs(x) + 1.0 + n, "label": f"p{n}"}
    if mode == "status":
        out.update(status="diverged", error="toy run diverged")
    elif mode == "nonfinite":
        out["cost"] = math.nan
        out["t_conv"] = math.inf
    elif mode == "bad_output":
        out["cost"] = [1.0, 2.0]
    if calls_dir:
        (Path(calls_dir) / f"{inputs_digest(inputs)}.{uuid.uuid4().hex}.call").touch()
    return out


def toy_run_batch(inputs_list: list) -> list:
    """Vectorized toy: :func:`toy_run` of every inputs dict, in one call (raises if any does)."""
    return [toy_run(inputs) for inputs in inputs_list]
