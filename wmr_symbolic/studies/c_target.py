"""The single-precision controller on a Cortex-M4F: cross-compiled, measured, run on QEMU.

* :func:`cross_compile` builds the float ``wmr.c`` (and ``wmr_guard.c``) of
  :mod:`wmr_symbolic.studies.c_float` with ``arm-none-eabi-gcc`` for a Cortex-M4F
  (:data:`ARM_FLAGS`, :data:`TARGET_FLAGS`: ``-std=c99 -Wall -Wextra -Wdouble-promotion
  -Wfloat-conversion -Wunsuffixed-float-constants -Werror``) and reads, per exported function,
  its code size (the ``.text`` sections of the function and of every function of the same
  object it calls, transitively, found from the relocations of its section; one section per
  function with ``-ffunction-sections``), the constant tables they read (``.rodata``), its
  stack use (``-fstack-usage``: the function's frame plus its deepest chain of calls in the
  object) and the undefined symbols of the object (``nm -u``):
  :func:`double_references` lists any soft-double helper (``__aeabi_d*``) or double math
  function among them.
* :func:`target_program_source` writes a bare-metal C program that evaluates functions on stored
  inputs (the exact float bits) and prints the exact output bits; compiled for the board it runs
  on ``qemu-system-arm -M mps2-an386`` (:func:`build_target_program`, :func:`run_on_qemu`; the
  start-up code, linker script and semihosting are package data ``wmr_symbolic/data/arm``),
  compiled for the host it is the reference (:func:`build_host_program`).  Both sides use
  ``-ffp-contract=off``: no fused multiply-add, so the float operations are the same IEEE
  operations on both; what may differ is the float math library (newlib against glibc).
* :func:`instruction_counts`: with ``-icount shift=0`` QEMU advances its virtual clock by 1 ns
  per executed instruction and the SysTick counter of the board runs from that clock, so the
  program's SysTick readings around ``repeats`` calls give executed instructions per call (a
  count of QEMU's instructions, not a cycle model of a real core; the scale is calibrated on a
  loop of known length).
"""

from __future__ import annotations

import re
import shutil
from importlib.resources import files
from pathlib import Path

import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.engines import build
from wmr_symbolic.engines.cfloat import DOUBLE_MATH_FUNCTIONS, FLOAT_WARNINGS

__all__ = ["ARM_GCC", "QEMU", "QEMU_MACHINE", "ARM_FLAGS", "TARGET_FLAGS", "missing_tools",
           "cross_compile", "double_references", "target_program_source",
           "build_target_program", "host_object", "build_host_program", "run_on_qemu",
           "parse_outputs", "instruction_counts", "CALIBRATION_LOOPS"]

#: The cross compiler (Debian packages gcc-arm-none-eabi, libnewlib-arm-none-eabi).
ARM_GCC = "arm-none-eabi-gcc"
#: The emulator (Debian package qemu-system-arm).
QEMU = "qemu-system-arm"
#: The emulated board: an MPS2 FPGA image with a Cortex-M4F (FPv4-SP FPU).
QEMU_MACHINE = "mps2-an386"
#: Code generation for a Cortex-M4F with its single-precision FPU.
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
#: Warnings (as errors), optimisation and floating-point flags of every single-precision build,
#: on the host and on the target (no contraction into fused multiply-adds on either side).
TARGET_FLAGS = ("-std=c99", "-Wall", "-Wextra", *FLOAT_WARNINGS, "-Werror", "-O2",
                "-ffp-contract=off")
#: Iterations of the two-instruction calibration loop of :func:`target_program_source`.
CALIBRATION_LOOPS = 1_000_000
_SOFT_DOUBLE = re.compile(r"^__aeabi_(d\w*|[fil]2d|ui2d|ul2d)$")


def missing_tools() -> list[str]:
    """The tools of this module that are not on ``PATH`` (``[]`` when all are there)."""
    return [t for t in (ARM_GCC, QEMU, "arm-none-eabi-nm", "arm-none-eabi-size")
            if shutil.which(t) is None]


def _data(name: str) -> Path:
    return Path(str(files("wmr_symbolic").joinpath("data", "arm", name)))


def double_references(undefined) -> list[str]:
    """The soft-double helpers and double math functions among ``undefined`` symbols.

    Parameters
    ----------
    undefined : iterable of str
        Undefined symbols of an object file (``nm -u``).

    Returns
    -------
    list of str
        ``__aeabi_dadd``, ``__aeabi_f2d``, ... and ``sin``, ``sqrt``, ... (sorted).
    """
    return sorted(s for s in set(undefined)
                  if _SOFT_DOUBLE.match(s) or s in DOUBLE_MATH_FUNCTIONS)


def cross_compile(folder, *, out_dir, functions, strict: bool = True,
                  optimize: str = "-O2") -> dict:
    """Compile a single-precision folder for the Cortex-M4F and measure each function.

    Parameters
    ----------
    folder : path-like
        Holds the single-precision ``wmr.c``, ``wmr.h``, ``wmr_guard.c``, ``wmr_guard.h``.
    out_dir : path-like
        Folder of the object files and ``.su`` files.
    functions : sequence of str
        Public names to measure (``wmr_controller_step`` ...; the guarded entry points too).
    strict : bool
        Compile with :data:`TARGET_FLAGS` (warnings as errors, default); ``False`` only
        ``-std=c99 <optimize> -ffp-contract=off`` (to look at what a double folder
        references).
    optimize : {"-O0", "-O1", "-O2", "-O3", "-Os"}
        The optimisation level of a build that is not ``strict`` (``-O0`` compiles a large
        folder in a fraction of the time of ``-O2``, to list what it references; its sizes
        are not those of the measured build); with ``strict`` it must be ``-O2`` (the level
        of :data:`TARGET_FLAGS`).

    Returns
    -------
    dict
        ``{"functions": {name: {"text_bytes", "stack_bytes", "rodata_bytes"}},
        "undefined": [...], "double_references": [...], "compiler": version line,
        "flags": [...], "objects": {"wmr.c": path, "wmr_guard.c": path}}``: per function the
        bytes of code, of stack (deepest chain) and of constant tables of what it runs in its
        object (a guarded entry point's count stops at the update in ``wmr.c``, which has a
        row of its own); the object files in ``out_dir`` (with ``strict``, the ``wmr.c``
        object is the one :func:`build_target_program` compiles: pass it as its
        ``wmr_object``).

    Raises
    ------
    wmr_symbolic.engines.build.CompileError
        The cross compiler is missing or rejects the code (a warning is an error).
    """
    levels = ("-O0", "-O1", "-O2", "-O3", "-Os")
    if optimize not in levels or (strict and optimize != "-O2"):
        raise WMRInputError(f"optimize: expected {'-O2 (strict)' if strict else levels}, found "
                            f"{optimize!r}")
    gen = Path(folder)
    out = artifacts.check_writable(out_dir)
    sizes, stack, undefined, calls, data = {}, {}, set(), {}, {}
    for src in ("wmr.c", "wmr_guard.c"):
        obj = out / (Path(src).stem + ".o")
        flags = TARGET_FLAGS if strict else ("-std=c99", optimize, "-ffp-contract=off")
        build.run_compiler([ARM_GCC, *ARM_FLAGS, *flags, "-ffunction-sections",
                            "-fdata-sections", "-fstack-usage", f"-I{gen}", "-c", gen / src,
                            "-o", obj], what=f"cross-compiling {src} for the Cortex-M4F")
        listing = build.run_compiler(["arm-none-eabi-size", "-A", obj],
                                     what=f"sizes of {obj.name}").stdout
        for line in listing.splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[0].startswith(".text.") and parts[1].isdigit():
                name = parts[0][len(".text."):].split(".")[0]   # drop .constprop.0 and kin
                sizes[name] = sizes.get(name, 0) + int(parts[1])
            elif len(parts) >= 2 and parts[0].startswith(".rodata.") and parts[1].isdigit():
                data[parts[0]] = int(parts[1])
        _references(obj, calls)
        for line in obj.with_suffix(".su").read_text(encoding="utf-8").splitlines():
            loc, nbytes, _ = line.rsplit("\t", 2)
            name = loc.rsplit(":", 1)[-1].split(".")[0]
            stack[name] = max(stack.get(name, 0), int(nbytes))
        nm = build.run_compiler(["arm-none-eabi-nm", "-u", obj], what=f"symbols of {obj.name}")
        undefined.update(ln.split()[-1] for ln in nm.stdout.splitlines() if ln.strip())
    report = {}
    for name in functions:
        if name not in sizes:
            raise WMRInputError(f"functions: expected exported functions of {gen / 'wmr.c'}, "
                                f"found {name!r} without code")
        code = _reachable(name, calls, sizes)
        report[name] = {"text_bytes": sum(sizes[f] for f in code),
                        "stack_bytes": _stack_depth(name, calls, sizes, stack, ()),
                        "rodata_bytes": sum(data[r] for r in set().union(
                            *(calls.get(f, set()) for f in code)) if r in data)}
    version = build.compiler_version(ARM_GCC).splitlines()[0]
    return {"functions": report, "undefined": sorted(undefined),
            "double_references": double_references(undefined), "compiler": version,
            "flags": [*ARM_FLAGS, *flags, "-ffunction-sections", "-fstack-usage"],
            "objects": {src: out / (Path(src).stem + ".o") for src in ("wmr.c", "wmr_guard.c")}}


def _references(obj, calls: dict) -> None:
    """Add to ``calls`` the symbols each ``.text.<f>`` section of ``obj`` refers to (its
    relocations: the functions it calls, the constant tables it reads)."""
    listing = build.run_compiler(["arm-none-eabi-readelf", "-rW", obj],
                                 what=f"relocations of {Path(obj).name}").stdout
    current = None
    for line in listing.splitlines():
        m = re.match(r"Relocation section '\.rel\.text\.([^'.]+)", line)
        if m:
            current = calls.setdefault(m.group(1), set())
            continue
        if line.startswith("Relocation section"):
            current = None
            continue
        parts = line.split()
        if current is not None and len(parts) >= 5 and re.match(r"^[0-9a-f]{8}$", parts[0]):
            sym = parts[4]
            current.add(sym if sym.startswith(".rodata.") else sym.split(".")[0])


def _reachable(name: str, calls: dict, sizes: dict) -> set:
    """The functions with code in the object that ``name`` runs: itself and what it calls,
    transitively (calls into another object or the C library are not followed)."""
    seen, todo = set(), [name]
    while todo:
        f = todo.pop()
        if f in seen or f not in sizes:
            continue
        seen.add(f)
        todo.extend(calls.get(f, ()))
    return seen


def _stack_depth(name: str, calls: dict, sizes: dict, stack: dict, chain: tuple) -> int:
    """Stack of ``name`` with its deepest chain of calls in the object (``-fstack-usage``
    frames; the generated code does not recurse)."""
    if name in chain:
        raise WMRInputError(f"functions: expected no recursion, found {' -> '.join(chain)}")
    callees = [f for f in calls.get(name, ()) if f in sizes and f != name]
    return stack.get(name, 0) + max((_stack_depth(f, calls, sizes, stack, chain + (name,))
                                     for f in callees), default=0)


# ----------------------------------------------------------------------------------------------
# the program on stored inputs
# ----------------------------------------------------------------------------------------------

def _bits(values) -> list[int]:
    return [int(b) for b in np.asarray(values, dtype=np.float32).ravel().view(np.uint32)]


def target_program_source(cases: dict, *, layout: dict, repeats: int = 0) -> str:
    """C99 text of the program that evaluates functions on stored float inputs.

    Parameters
    ----------
    cases : dict of str to list of list of array_like
        ``{function: [sample inputs: one array per input (its nonzeros)]}``.
    layout : dict of str to dict
        ``{function: manifest entry}`` (``inputs``/``outputs`` with ``nnz``, ``sz_*``) of
        :func:`wmr_symbolic.engines.codegen.generate_c`.
    repeats : int
        With ``repeats > 0`` the program also calls every function ``repeats`` times on its
        first sample between two SysTick readings and prints ``ticks <function> <count>``
        (the target build only, ``wmr_target.h``), then ``ticks calibration <count>`` of
        :data:`CALIBRATION_LOOPS` iterations of a two-instruction loop (``subs``, ``bne``).

    Returns
    -------
    str
        Prints one line ``<function> <sample> <hex bits of every output nonzero>`` per case.
    """
    lines = ["/* Evaluation of the single-precision controller on stored inputs "
             "(wmr_symbolic.studies.c_target). */",
             "#include <string.h>", '#include "wmr.h"', "#ifdef WMR_HOST", "#include <stdio.h>",
             "static void put(const char* s) { fputs(s, stdout); }", "#else",
             '#include "wmr_target.h"', "static void put(const char* s) { wmr_target_write(s); }",
             "#endif", "",
             "static void put_hex(unsigned int v) {",
             "  char buf[10];", "  int i;", "  buf[0] = ' ';",
             "  for (i = 0; i < 8; ++i) buf[1 + i] = \"0123456789abcdef\"[(v >> (28 - 4 * i)) & 15u];",
             "  buf[9] = 0;", "  put(buf);", "}", "",
             "static void put_uint(unsigned int v) {",
             "  char buf[12];", "  int i = 11;", "  buf[i] = 0;",
             "  do { buf[--i] = (char)('0' + v % 10u); v /= 10u; } while (v);", "  put(buf + i);",
             "}", ""]
    main = ["int main(void) {", "  unsigned int k, u;", "  float v;"]
    if repeats:
        main += ["#ifndef WMR_HOST", "  unsigned int t0, t1, r;", "#endif"]
    for fi, (name, samples) in enumerate(cases.items()):
        e = layout[name]
        ins = [i["nnz"] for i in e["inputs"]]
        outs = [o["nnz"] for o in e["outputs"]]
        flat = []
        for s in samples:
            if len(s) != len(ins):
                raise WMRInputError(f"cases[{name!r}]: expected {len(ins)} inputs per sample, "
                                    f"found {len(s)}")
            for a, n in zip(s, ins):
                b = _bits(a)
                if len(b) != n:
                    raise WMRInputError(f"cases[{name!r}]: expected {n} values, found {len(b)}")
                flat += b
        stride = sum(ins)
        lines.append(f"static const unsigned int in{fi}[{max(1, len(flat))}] = {{"
                     + ", ".join(f"0x{b:08x}u" for b in flat) + "};")
        main += ["  {", f"    float x[{max(1, stride)}], y[{max(1, sum(outs))}];",
                 f"    const float* arg[{max(1, e['sz_arg'])}];",
                 f"    float* res[{max(1, e['sz_res'])}];",
                 f"    casadi_int iw[{max(1, e['sz_iw'])}];", f"    float w[{max(1, e['sz_w'])}];"]
        pos = 0
        for i, n in enumerate(ins):
            main.append(f"    arg[{i}] = x + {pos};")
            pos += n
        pos = 0
        for j, n in enumerate(outs):
            main.append(f"    res[{j}] = y + {pos};")
            pos += n
        main += [f"    for (k = 0; k < {len(samples)}u; ++k) {{",
                 f"      memcpy(x, in{fi} + k * {stride}u, sizeof x);",
                 f"      if ({name}(arg, res, iw, w, 0) != 0) return 1;",
                 f"      put(\"{name} \");", "      put_uint(k);",
                 f"      for (u = 0; u < {sum(outs)}u; ++u) {{",
                 "        v = y[u];",
                 "        { unsigned int b; memcpy(&b, &v, sizeof b); put_hex(b); }",
                 "      }", "      put(\"\\n\");", "    }"]
        if repeats:
            main += ["#ifndef WMR_HOST", f"    memcpy(x, in{fi}, sizeof x);",
                     "    wmr_systick_start();", "    t0 = wmr_systick_value();",
                     f"    for (r = 0; r < {repeats}u; ++r) (void){name}(arg, res, iw, w, 0);",
                     "    t1 = wmr_systick_value();",
                     f"    put(\"ticks {name} \");", "    put_uint((t0 - t1) & 0xFFFFFFu);", "    put(\"\\n\");",
                     "#endif"]
        main.append("  }")
    if repeats:
        main += ["#ifndef WMR_HOST", "  wmr_systick_start();", "  t0 = wmr_systick_value();",
                 f"  {{ register unsigned int c __asm__(\"r0\") = {CALIBRATION_LOOPS}u;",
                 "    __asm__ volatile(\"1: subs %0, %0, #1\\n\\tbne 1b\" : \"+r\"(c)); }",
                 "  t1 = wmr_systick_value();", "  put(\"ticks calibration \");",
                 "  put_uint((t0 - t1) & 0xFFFFFFu);", "  put(\"\\n\");", "#endif"]
    main += ["  (void)v;", "  return 0;", "}", ""]
    return "\n".join(lines + [""] + main)


def _object(wmr_object, folder: Path) -> Path:
    """``wmr_object`` checked: an existing object file (a path), or the folder's ``wmr.c``."""
    if wmr_object is None:
        return folder / "wmr.c"
    obj = Path(wmr_object)
    if obj.suffix != ".o" or not obj.is_file():
        raise WMRInputError(f"wmr_object: expected an existing object file (.o) compiled from "
                            f"{folder / 'wmr.c'}, found {str(obj)!r}")
    return obj


def build_target_program(folder, *, source: str, out_dir, name: str = "wmr_target",
                         wmr_object=None) -> Path:
    """Link ``source`` with the float ``wmr.c`` and the start-up code into a bare-metal ELF.

    No C start files and no stdio (``-nostartfiles``; output over semihosting); newlib's libm
    for ``sinf``, ``sqrtf`` ... and libc for ``memcpy``.

    ``wmr_object``: the object of the folder's ``wmr.c`` compiled by :func:`cross_compile`
    (``["objects"]["wmr.c"]``: the same compiler and code flags; ``-fstack-usage`` only writes
    the ``.su`` file), linked in place of compiling ``wmr.c`` again (the same code).
    """
    gen = Path(folder)
    wmr = _object(wmr_object, gen)
    out = artifacts.check_writable(out_dir)
    src = out / (name + ".c")
    src.write_text(source, encoding="utf-8")
    elf = out / (name + ".elf")
    build.run_compiler([ARM_GCC, *ARM_FLAGS, *TARGET_FLAGS, "-nostartfiles", "-ffunction-sections",
                        "-fdata-sections", "-Wl,--gc-sections", f"-T{_data('mps2_an386.ld')}",
                        f"-I{gen}", f"-I{_data('wmr_target.h').parent}", "-o", elf, src,
                        wmr, _data("startup.c"), "-lm", "-lc", "-lnosys"],
                       what=f"linking {name}.elf for {QEMU_MACHINE}")
    return elf


def host_object(folder, *, out_dir, compiler: str = "cc") -> Path:
    """The folder's ``wmr.c`` compiled for the host as :func:`build_host_program` compiles it
    (:data:`TARGET_FLAGS`, ``-DWMR_HOST``), ``out_dir/wmr_host.o``: one compilation for every
    host program of the folder (its ``wmr_object``)."""
    gen = Path(folder)
    out = artifacts.check_writable(out_dir)
    obj = out / "wmr_host.o"
    build.run_compiler([compiler, *TARGET_FLAGS, "-DWMR_HOST", f"-I{gen}", "-c", gen / "wmr.c",
                        "-o", obj], what="compiling wmr.c for the host")
    return obj


def build_host_program(folder, *, source: str, out_dir, name: str = "wmr_host",
                       compiler: str = "cc", math_source: str | None = None,
                       wmr_object=None) -> Path:
    """The same program for the host (``-DWMR_HOST``: output with ``fputs``).

    ``math_source``: C text defining ``wmr_math_sinf`` and ``wmr_math_cosf``, used in place of
    the host's ``sinf`` and ``cosf`` (macros in a header included first; e.g. a
    table of the target's values, to show what the two math libraries account for).
    ``wmr_object``: the folder's ``wmr.c`` compiled by :func:`host_object` with the same
    ``compiler``, linked in place of compiling ``wmr.c`` again (not with ``math_source``, whose
    header changes ``wmr.c``).
    """
    gen = Path(folder)
    if wmr_object is not None and math_source is not None:
        raise WMRInputError("wmr_object: expected None with a math_source (its header is "
                            "included in wmr.c), found an object file")
    wmr = _object(wmr_object, gen)
    out = artifacts.check_writable(out_dir)
    src = out / (name + ".c")
    src.write_text(source, encoding="utf-8")
    exe = out / name
    extra = []
    if math_source is not None:
        (out / (name + "_math.c")).write_text(math_source, encoding="utf-8")
        head = out / (name + "_math.h")   # after <math.h>, so that its declarations stay
        head.write_text("#include <math.h>\n#define sinf wmr_math_sinf\n#define cosf "
                        "wmr_math_cosf\nfloat wmr_math_sinf(float x);\nfloat "
                        "wmr_math_cosf(float x);\n", encoding="utf-8")
        extra = ["-include", head, out / (name + "_math.c")]
    build.run_compiler([compiler, *TARGET_FLAGS, "-DWMR_HOST", f"-I{gen}", "-o", exe, src,
                        wmr, *extra, "-lm"], what=f"compiling {name} for the host")
    return exe


def run_on_qemu(elf, *, icount: bool = True, timeout: float = 120.0) -> str:
    """Run a program of :func:`build_target_program` on ``qemu-system-arm`` and return its
    output (``-icount shift=0``: deterministic, one virtual ns per instruction)."""
    cmd = [QEMU, "-M", QEMU_MACHINE, "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", *(["-icount", "shift=0"] if icount
                                                                 else []), "-kernel", elf]
    run = build.run_compiler(cmd, what=f"running {Path(elf).name} on {QEMU} {QEMU_MACHINE}",
                             timeout=timeout)
    return run.stdout + run.stderr   # QEMU writes semihosting SYS_WRITE0 text to stderr


def parse_outputs(text: str) -> dict:
    """``{(function, sample): float32 array}`` and ``{"ticks": {name: count}}`` of a program's
    output."""
    values, ticks = {}, {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "ticks":
            ticks[parts[1]] = int(parts[2])
        elif len(parts) >= 2:
            bits = np.array([int(h, 16) for h in parts[2:]], dtype=np.uint32)
            values[(parts[0], int(parts[1]))] = bits.view(np.float32)
    return {"values": values, "ticks": ticks}


def instruction_counts(ticks: dict, *, repeats: int) -> dict:
    """Instructions per call from the SysTick counts of a program run with ``repeats``.

    The calibration loop executes exactly ``2 * CALIBRATION_LOOPS`` instructions; its count of
    SysTick ticks gives the instructions per tick (QEMU's virtual clock under ``-icount
    shift=0``).  Returns ``{function: instructions per call}`` (resolution: one tick over
    ``repeats`` calls).
    """
    if not ticks.get("calibration"):
        raise WMRInputError(f"ticks: expected a non-zero calibration count, found {ticks}")
    per_tick = 2.0 * CALIBRATION_LOOPS / ticks["calibration"]
    return {name: n * per_tick / repeats for name, n in ticks.items() if name != "calibration"}


#: Calls per function between the two SysTick readings of :func:`target_report`.
REPEATS = 200
#: Random input sets per function of the emulator-against-host comparison.
TARGET_SAMPLES = 16


def ulp_differences(got: dict, ref: dict) -> dict:
    """``{function: largest difference in units in the last place}`` over the outputs of two
    runs (:func:`parse_outputs` values of the same cases)."""
    if set(got) != set(ref):
        raise WMRInputError(f"got: expected the cases {sorted(ref)}, found {sorted(got)}")
    out = {}
    for (name, _), b in ref.items():
        a = got[(name, _)]
        d = int(np.abs(a.view(np.int32).astype(np.int64) - b.view(np.int32).astype(np.int64))
                .max()) if b.size else 0
        out[name] = max(out.get(name, 0), d)
    return out


def target_report(folder, *, manifest, functions, samples, out_dir,
                  host_wmr_object=None) -> dict:
    """Everything the README says about the Cortex-M4F: sizes, stack, double references,
    instructions per call on QEMU and the emulator against the host float build.

    Parameters
    ----------
    folder : path-like
        The single-precision folder.
    manifest : dict
        Its manifest.
    functions : sequence of str
        The functions to run on the emulator (``wmr_controller_step`` ...).
    samples : dict of str to list
        ``{function: [sample inputs]}`` (:func:`target_program_source` ``cases``).
    out_dir : path-like
        Folder of the build products.
    host_wmr_object : path-like, optional
        The folder's ``wmr.c`` compiled for the host (:func:`host_object`), shared with other
        host programs of the folder (default: compiled here).

    The ELF links the ``wmr.c`` object of :func:`cross_compile` (compiled once).

    Returns
    -------
    dict
        ``{"build": cross_compile(...), "instructions": {function: per call},
        "ulp": {function: max ulp}, "compiler", "machine"}``.
    """
    missing = missing_tools()
    if missing:
        raise build.CompileError(f"the Cortex-M4F report: expected {missing} on PATH (Debian "
                                 f"packages gcc-arm-none-eabi, libnewlib-arm-none-eabi, "
                                 f"qemu-system-arm), found them missing")
    out = artifacts.check_writable(out_dir)
    guarded = [g["function"] for g in manifest.get("guard", {}).values()]
    measured = list(functions) + [g for g in guarded if g not in functions]
    b = cross_compile(folder, out_dir=out, functions=measured)
    cases = {n: samples[n] for n in functions}
    src = target_program_source(cases, layout=manifest["functions"], repeats=REPEATS)
    elf = build_target_program(folder, source=src, out_dir=out,
                               wmr_object=b["objects"]["wmr.c"])
    host = build_host_program(folder, source=src, out_dir=out, wmr_object=host_wmr_object)
    got = parse_outputs(run_on_qemu(elf))
    ref = parse_outputs(build.run_compiler([host], what="the host float program").stdout)
    return {"build": b, "instructions": instruction_counts(got["ticks"], repeats=REPEATS),
            "ulp": ulp_differences(got["values"], ref["values"]), "machine": QEMU_MACHINE,
            "emulator": build.compiler_version(QEMU).splitlines()[0]}
