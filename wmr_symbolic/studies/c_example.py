"""The pure-C example of the generated folder, and the templates every generated C text is filled from.

:func:`fill_template` fills a package data file ``wmr_symbolic/data/c/*.in`` (``@key@``
placeholders); :func:`example_scenario_source`, :func:`example_source`,
:func:`guarded_example_source` and :func:`signals_source` write the example ``example/*.c``
of a configuration (the closed loop in C, as the simulator runs it, with the multi-rate critic
step where the configuration has one); :func:`build_example`, :func:`build_guarded_example` and
:func:`run_example` compile and run it as its Makefile does.  The folder itself is
:mod:`wmr_symbolic.studies.c_folder`.
"""

from __future__ import annotations

import string
from importlib.resources import files
from pathlib import Path

import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.engines import build, codegen, cverify
from wmr_symbolic.studies.c_export import (
    BASENAME,
    COMMAND,
    EXAMPLE_BASENAME,
    EXAMPLE_PREFIX,
    N_MONITOR,
    SIGNAL_STAGES,
    signals_function,
)
from wmr_symbolic.studies.c_guard import GUARD_BASENAME

__all__ = ["fill_template", "example_source", "example_scenario_source",
           "guarded_example_source", "signals_source", "build_example",
           "build_guarded_example", "run_example"]


class _Template(string.Template):
    """``@name@`` placeholders (as in autoconf's ``.in`` files): the C, Makefile and Markdown
    text itself uses ``$``, ``{}`` and ``%``, and a lone ``@`` (``$@`` in the Makefile) stays."""

    delimiter = "@"
    flags = 0
    pattern = (r"@(?:(?P<named>[a-z_][a-z0-9_]*)@|(?P<escaped>(?!))|(?P<braced>(?!))"
               r"|(?P<invalid>(?!)))")


def fill_template(name: str, **values) -> str:
    """The package data file ``wmr_symbolic/data/c/<name>`` with its placeholders filled.

    Parameters
    ----------
    name : str
        File name in ``data/c`` (``README.md.in``, ``example_main.c.in``, ...).
    **values : str
        The text of every ``@key@`` placeholder of the file, by key.

    Raises
    ------
    wmr_symbolic.core.errors.WMRInputError
        The keys given are not exactly the placeholders of the file.
    """
    text = files("wmr_symbolic").joinpath("data", "c", name).read_text(encoding="utf-8")
    template = _Template(text)
    wanted = sorted(template.get_identifiers())
    if wanted != sorted(values):
        raise WMRInputError(f"{name}: expected values for the placeholders {wanted}, found "
                            f"{sorted(values)}")
    return template.substitute({k: str(v) for k, v in values.items()})


def _c(x: float) -> str:
    r = repr(float(x))
    return r if ("." in r or "e" in r or "inf" in r or "nan" in r) else r + ".0"


def _signals_text(cfg) -> str:
    """The reference and disturbance of a scenario in a few words (example headers, README)."""
    r = cfg.reference
    ref = {"line": f"straight line at {r.speed:g} m/s",
           "circle": f"circle of radius {r.radius:g} m at {r.speed:g} m/s",
           "switch": f"straight line at {r.speed:g} m/s, then from t = {r.switch_time:g} s a "
                     f"circle of radius {r.radius:g} m"}[r.kind]
    d = cfg.disturbance
    dist = (f"torque disturbance and wheel slip from t = {d.onset:g} s" if d.active
            else "no disturbance")
    return f"{ref}, {dist}"


def _numbers(values) -> str:
    return ", ".join(_c(v) for v in values)


def _step_layout(loop) -> tuple:
    """``(n_out, d_hat index)`` of the primary controller step, whose inputs the examples pass
    as ``(meas, ref, W, eta, t)``."""
    ctrl = loop.controller
    if list(ctrl.name_in()) != ["meas", "ref", "W", "eta", "t"] or "d_hat" not in list(
            ctrl.name_out()):
        raise codegen.CodegenError(f"wmr_controller_step: expected inputs (meas, ref, W, eta, t) "
                                   f"and an output d_hat for the examples, found "
                                   f"{list(ctrl.name_in())} -> {list(ctrl.name_out())}")
    return ctrl.n_out(), list(ctrl.name_out()).index("d_hat")


def _critic_helper(loop) -> str:
    """The multi-rate critic's update for ``example/scenario.h`` (empty without one): the
    interval macro and ``critic_update``, which calls ``wmr_critic_step`` and writes W only when
    every new weight is finite."""
    if loop.critic_step is None:
        return ""
    n = loop.layout.n_weights
    return f"""
/* the critic's multi-rate update (controller.critic_interval = CRITIC_INTERVAL): at the
   samples k = 0, CRITIC_INTERVAL, 2 CRITIC_INTERVAL, ... W <- wmr_critic_step(meas, ref, W,
   eta, CRITIC_INTERVAL * DT) from the sample's measurement, before the sample's controller
   step, as the simulated loop does (the controller step holds W).  W is written only when
   every new weight is finite; returns 1 otherwise, or when the generated function fails. */
#define CRITIC_INTERVAL {loop.critic_interval}L
static int critic_update(const casadi_real* meas, const casadi_real* ref, casadi_real* W,
                         const casadi_real* eta) {{
  const casadi_real* arg[MAX1(wmr_critic_step_SZ_ARG)];
  casadi_real* res[MAX1(wmr_critic_step_SZ_RES)];
  casadi_int iw[MAX1(wmr_critic_step_SZ_IW)];
  casadi_real w[MAX1(wmr_critic_step_SZ_W)];
  casadi_real h = (casadi_real)CRITIC_INTERVAL * DT, W_next[{n}];
  int i;
  arg[0] = meas; arg[1] = ref; arg[2] = W; arg[3] = eta; arg[4] = &h;
  res[0] = W_next;
  if (wmr_critic_step(arg, res, iw, w, 0) != 0) return 1;
  for (i = 0; i < {n}; ++i) if (!(W_next[i] - W_next[i] == 0)) return 1;  /* NaN or Inf */
  for (i = 0; i < {n}; ++i) W[i] = W_next[i];
  return 0;
}}
"""


def _critic_call(loop, *, main: bool) -> str:
    """The call of ``critic_update`` in ``example/main.c`` (``main``) or
    ``example/guarded.c`` (empty without a multi-rate critic)."""
    if loop.critic_step is None:
        return ""
    if main:
        return f"""
    if (k % CRITIC_INTERVAL == 0) {{   /* the critic's update, before the sample's step */
      casadi_real meas[8];
      if (stage_signals(t, ref, slip_rate, slip_acc, tau_d) != 0
          || measurement(z, slip_rate, slip_acc, meas) != 0
          || critic_update(meas, ref, z + 5, z + {loop.layout.eta.start}) != 0) {{
        fprintf(stderr, "the critic's update failed at t = %g\\n", t);
        return 1;
      }}
    }}"""
    return """    /* the critic's update every CRITIC_INTERVAL samples, before the guarded sample */
    if (k % CRITIC_INTERVAL == 0 && critic_update(meas, ref, W, eta) != 0) {
      fprintf(stderr, "the critic's update failed at t = %g\\n", t);
      return 1;
    }
"""


def example_scenario_source(*, loop, digest: str, command: str = COMMAND) -> str:
    """C99 text of ``example/scenario.h``: the configured scenario for both examples.

    Its time step, initial state ``xp0``, ``W0``, ``d_hat0``, the true plant parameters, and
    static helpers: the signals at the RK4 stage times (the generated
    ``wmr_example_signals``, :func:`~wmr_symbolic.studies.c_export.signals_function`), the
    plant rate, the measurement and the observer's initial state
    ``eta0 = d_hat0 − rho(x0)`` computed from ``wmr_controller_step`` (its ``d_hat`` output
    with ``eta = 0`` is ``rho(x0)``).

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        The exported closed loop (any reference and disturbance).
    digest : str
        Inputs hash for the header.
    command : str
        Command recorded in the header.
    """
    cfg = loop.config
    n_out, d_hat_index = _step_layout(loop)
    return fill_template(
        "example_scenario.h.in", header=artifacts.commented_header(command, digest, "c"),
        scenario=cfg.name, stages=SIGNAL_STAGES, steps=cfg.steps, dt=_c(cfg.dt),
        xp0=_numbers(list(cfg.pose0) + list(cfg.wheel_speeds0)), w0=_numbers(cfg.W0),
        d_hat0=_numbers(cfg.d_hat0), p_plant=_numbers(cfg.plant_params.vector()),
        step_n_out=n_out, d_hat_index=d_hat_index, n_weights=loop.layout.n_weights,
        critic_helper=_critic_helper(loop))


def example_source(*, loop, digest: str, command: str = COMMAND) -> str:
    """C99 source of ``example/main.c``: the configured closed loop in pure C.

    The scenario's reference and disturbance (any kind) at the three RK4 stage times come from
    ``wmr_example_signals`` (``example/signals.c``, generated from the configuration); the
    observer's initial state from ``example/scenario.h`` (:func:`example_scenario_source`).

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        The exported closed loop.
    digest : str
        Inputs hash for the header.
    command : str
        Command recorded in the header.

    Returns
    -------
    str
    """
    cfg = loop.config
    return fill_template(
        "example_main.c.in", header=artifacts.commented_header(command, digest, "c"),
        scenario=cfg.name, t_final=f"{cfg.t_final:g}", rate_hz=f"{1 / cfg.dt:g}",
        signals_text=_signals_text(cfg), nz=loop.layout.nz, n_monitor=N_MONITOR,
        n_weights=loop.layout.n_weights, eta_index=loop.layout.eta.start,
        j_index=loop.layout.J, critic_call=_critic_call(loop, main=True))


def guarded_example_source(*, loop, digest: str, command: str = COMMAND) -> str:
    """C99 source of ``example/guarded.c``: the guarded controller on the configured scenario.

    One ``wmr_controller_guarded`` call per sample with the torque held over the sample and the
    plant integrated by RK4 of ``wmr_plant_rhs``, the observer started at
    ``eta0 = d_hat0 − rho(x0)``; CSV rows ``t, xp, tau, status``.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        The exported closed loop.
    digest : str
        Inputs hash for the header.
    command : str
        Command recorded in the header.
    """
    cfg = loop.config
    return fill_template(
        "example_guarded.c.in", header=artifacts.commented_header(command, digest, "c"),
        scenario=cfg.name, t_final=f"{cfg.t_final:g}", rate_hz=f"{1 / cfg.dt:g}",
        signals_text=_signals_text(cfg), n_weights=loop.layout.n_weights,
        critic_call=_critic_call(loop, main=False))


def signals_source(*, loop, digest: str, command: str = COMMAND) -> tuple:
    """C99 text of ``example/signals.c`` and ``signals.h``: ``wmr_example_signals``.

    Generated with :func:`wmr_symbolic.engines.codegen.generate_c` (prefix
    :data:`~wmr_symbolic.studies.c_export.EXAMPLE_PREFIX`, so no symbol clashes with ``wmr.c``)
    from :func:`~wmr_symbolic.studies.c_export.signals_function`; the header records the
    inputs hash ``digest`` of ``wmr.c``, which the scenario is part of.

    Returns
    -------
    (str, str, casadi.Function)
        The ``.c`` and the ``.h`` text, and the function (for the round-trip check).
    """
    import tempfile
    f = signals_function(loop)
    with tempfile.TemporaryDirectory(prefix="wmr-signals-") as tmp:
        m = codegen.generate_c({f.name(): f}, out_dir=tmp, basename=EXAMPLE_BASENAME,
                               prefix=EXAMPLE_PREFIX, command=command,
                               inputs={"wmr_inputs_sha256": digest})
        own = artifacts.commented_header(command, m["inputs_sha256"], "c")
        texts = []
        for ext in (".c", ".h"):
            text = Path(tmp, EXAMPLE_BASENAME + ext).read_text(encoding="utf-8")
            if not text.startswith(own):
                raise codegen.CodegenError(f"{EXAMPLE_BASENAME}{ext}: expected the generated "
                                           f"header at the start, found none")
            texts.append(artifacts.commented_header(command, digest, "c") + text[len(own):])
    return texts[0], texts[1], f




# ----------------------------------------------------------------------------------------------
# building and running the example
# ----------------------------------------------------------------------------------------------

def build_example(*, generated_dir="generated", out_dir, compiler: str = "cc",
                  flags=build.DEFAULT_FLAGS, optimize: str = "-O2",
                  timeout: float = 600.0) -> Path:
    """Compile ``example/main.c`` with ``example/signals.c`` and ``wmr.c`` into
    ``<out_dir>/wmr_example``.

    The one-line equivalent of ``make`` in ``generated/example`` (same flags), usable on a copy
    elsewhere (tests build in a temporary folder).  Returns the executable; a compiler failure
    raises :class:`~wmr_symbolic.engines.build.CompileError` with its stderr, as in
    :func:`~wmr_symbolic.engines.cverify.build_program`.
    """
    return _build_example_program("main.c", "wmr_example", generated_dir=generated_dir,
                                  out_dir=out_dir, compiler=compiler, flags=flags,
                                  optimize=optimize, timeout=timeout)


def build_guarded_example(*, generated_dir="generated", out_dir, compiler: str = "cc",
                          flags=build.DEFAULT_FLAGS, optimize: str = "-O2",
                          timeout: float = 600.0) -> Path:
    """Compile ``example/guarded.c`` with ``signals.c``, ``wmr.c`` and ``wmr_guard.c`` into
    ``<out_dir>/wmr_guarded_example`` (as its Makefile does); see :func:`build_example`."""
    return _build_example_program("guarded.c", "wmr_guarded_example",
                                  generated_dir=generated_dir, out_dir=out_dir,
                                  compiler=compiler, flags=flags, optimize=optimize,
                                  timeout=timeout)


def _build_example_program(main: str, name: str, *, generated_dir, out_dir, compiler, flags,
                           optimize, timeout) -> Path:
    gen = Path(generated_dir)
    sources = [gen / "example" / main, gen / "example" / f"{EXAMPLE_BASENAME}.c",
               gen / (BASENAME + ".c")]
    if main == "guarded.c":
        sources.append(gen / (GUARD_BASENAME + ".c"))
    missing = [str(p.relative_to(gen)) for p in sources if not p.is_file()]
    if missing:
        raise WMRInputError(f"generated_dir: expected {', '.join(str(p.relative_to(gen)) for p in sources)} "
                            f"in {str(gen)!r}, found {', '.join(missing)} missing")
    return cverify.build_program(sources, out_dir=out_dir, name=name,
                                 include_dirs=[gen, gen / "example"], flags=flags,
                                 optimize=optimize, compiler=compiler, timeout=timeout)


def run_example(exe, *, out_csv, timeout: float = 600.0) -> np.ndarray:
    """Run the example executable and read its CSV (rows: samples; columns: t, z).

    Returns
    -------
    numpy.ndarray, shape (K, 1 + nz)
        (``nz`` = the exported loop's ``layout.nz``)
    """
    build.run_compiler([exe, out_csv], what=f"running {Path(exe).name}", timeout=timeout)
    return np.loadtxt(out_csv, delimiter=",", skiprows=1, ndmin=2)
