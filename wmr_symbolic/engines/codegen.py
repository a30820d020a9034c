"""Generic C code generation and compilation of CasADi functions.

This module turns a set of named :class:`casadi.Function` objects into **one** C99 source file
plus header and JSON manifest (:func:`generate_c`, documented symbols :func:`expected_symbols`),
compiles it with the system C compiler (:func:`compile_shared`) and lists the symbols a shared
object exports (:func:`exported_symbols`).  :func:`fewer_operations` rewrites an SX function's
expression graph to fewer operations before generation (values equal to rounding), and
:func:`count_c_statements` counts what reaches the generated C body.  Checking the compiled
code against the in-memory functions and running it under the sanitizers is
:mod:`wmr_symbolic.engines.cverify`.  It knows nothing about the wheeled mobile robot; the WMR
functions are passed in by the caller.

Code-generation options (CasADi 3.8.2, verified)
-----------------------------------------------
* ``casadi_real = "double"``.  With ``"float"`` the library builds and :func:`casadi.external`
  loads it without complaint, but every result is garbage (the caller passes ``double`` buffers).
* ``casadi_int = "long long int"`` (CasADi's own default, 8 bytes, what the Python build of
  CasADi uses for ``casadi_int``).  With ``"int"`` the library builds but
  ``casadi.external`` *segfaults* the Python process while reading the sparsity patterns;
  ``"long int"`` happens to work on LP64 Linux only.  Neither option is configurable here, and
  :func:`~wmr_symbolic.engines.cverify.verify_external` calls the library's
  ``<prefix>casadi_int_size`` / ``<prefix>casadi_real_size`` through :mod:`ctypes` before
  loading it, so a library built with other types is rejected with an error instead of crashing
  or returning garbage.
* ``with_header = True``, ``with_mem = False``, ``main = False``, ``mex = False``.
* Optional (``casadi_options``, :data:`EXTRA_CASADI_OPTIONS`): ``avoid_stack`` puts the work
  variables in ``w`` instead of local variables (slower: about +10 % for the WMR controller
  step); ``unroll_args`` is not offered, it adds an ``F_unrolled`` entry point per function.
* ``cse`` (an option of each SX function, not of the generator) does reach the generated code:
  one C statement per instruction.  GCC at ``-O2`` already merges the same common
  subexpressions in C, so ``cse`` alone does not change the time of the WMR controller step
  (882 -> 574 statements, the same 86 ns); :func:`fewer_operations` does (350 statements,
  about 52 ns, see ``wmr_symbolic.studies.c_folder.bench_codegen_options``).
* ``prefix``: CasADi appends ``_`` to its ``prefix`` option for *internal* symbols
  (``prefix="wmr_"`` would give ``wmr__sq``), so the symbol prefix ``"wmr_"`` is passed to CasADi
  as ``"wmr"``.  The CasADi prefix only renames internal helpers (``wmr_sq``, ``wmr_copy``,
  ``wmr_casadi_version``, ...); the public entry points are named after the functions, so every
  function name must itself start with the prefix (``wmr_controller_tau`` ...).

Symbols
-------
For every function ``F`` the generated file exports exactly (see :func:`expected_symbols`)::

    F  F_checkout  F_release  F_incref  F_decref  F_n_in  F_n_out  F_default_in
    F_name_in  F_name_out  F_sparsity_in  F_sparsity_out  F_work  F_work_bytes

plus, once per file, ``<prefix>casadi_version``, ``<prefix>casadi_int_size`` and
``<prefix>casadi_real_size``.  CasADi also emits a few *non-static* internal helpers
(``<prefix>sq``, ``<prefix>copy``, ``<prefix>fill`` ... depending on the operations used).  They
carry the prefix, so they cannot collide with other code, but they are not part of the API:
:func:`compile_shared` builds with ``-fvisibility=hidden -DGCC_HASCLASSVISIBILITY`` (the switch
CasADi's ``CASADI_SYMBOL_EXPORT`` macro honours) so that only the documented entry points are
exported from the shared object.  The header also defines ``F_SZ_ARG``, ``F_SZ_RES``,
``F_SZ_IW`` and ``F_SZ_W``.

Warnings
--------
CasADi gives every function the uniform signature
``int F(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)``
and does not use all of the parameters, so ``-Wextra -Werror`` fails on ``-Wunused-parameter``
(the only warning seen with ``-std=c99 -pedantic -Wall -Wextra``).  :func:`generate_c` therefore
wraps the source in ``#pragma GCC diagnostic push / ignored "-Wunused-parameter" / pop``
(guarded by ``__GNUC__``, which GCC and Clang define; other compilers do not warn about unused
parameters at their default levels).  No other warning is suppressed.

Memory and thread safety of the generated C API
-----------------------------------------------
* **No dynamic allocation.**  :func:`generate_c` refuses a source that calls ``malloc``,
  ``calloc``, ``realloc``, ``free`` or ``alloca``.  All working memory is passed in by the
  caller: ``arg`` (``F_SZ_ARG`` input pointers), ``res`` (``F_SZ_RES`` output pointers),
  ``iw`` (``F_SZ_IW`` ``casadi_int``) and ``w`` (``F_SZ_W`` ``casadi_real``); the sizes are also
  returned at run time by ``F_work`` (counts) and ``F_work_bytes`` (bytes), and recorded in the
  manifest.  They are the sizes of the *generated* code, which can be smaller than
  ``Function.sz_w()`` of the in-memory function (CasADi's SX virtual machine keeps one work
  entry per register, the generated C uses local variables instead): e.g. 0 instead of 5 for a
  small SX function, 363 instead of 464 for the RK4 mapaccum of the tests.  A C caller must use
  the generated values (``F_SZ_*`` or ``F_work``).  (``casadi.external(...).sz_arg()``
  is larger again: the wrapper adds ``n_in``/``n_out`` slots of its own.)  Only the first
  ``n_in`` / ``n_out`` entries of ``arg`` / ``res`` are set by the caller; the rest is
  scratch space the function uses for nested calls.  Inputs and outputs are the *nonzeros*
  of each argument in column-major (CCS) order; ``F_sparsity_in(i)`` returns the pattern
  ``{nrow, ncol, colind[ncol+1], row[nnz]}`` (or the compact dense form ``{nrow, ncol, 1}``).
  A null ``arg[i]`` means "all zeros"; a null ``res[i]`` means "do not compute this output".
* **Re-entrancy.**  For the functions generated here (SX functions and MX graphs of them,
  including ``map``/``mapaccum``), the generated code has no mutable static data:
  ``F_checkout`` returns ``0``, ``F_release``/``F_incref``/``F_decref`` are empty, and ``mem`` is
  unused.  :func:`generate_c` checks this (manifest key ``"stateless"``) and raises otherwise.
  Concurrent calls from several threads are therefore safe **provided each thread uses its own
  ``arg``, ``res``, ``iw`` and ``w`` arrays** (and its own output buffers).
* **checkout/release are not thread-safe in general.**  For functions that need a memory object
  (embedded solvers, externals, ``with_mem``), CasADi generates ``F_checkout``/``F_release``
  around *unprotected* static counters and a static stack of ``CASADI_MAX_NUM_THREADS`` memory
  slots (``F_mem_counter``, ``F_unused_stack``), and ``F_incref``/``F_decref`` around static
  reference counts.  Such code must call ``F_incref`` and ``F_checkout`` once per thread during
  initialisation, under a lock (or from one thread), keep the returned ``mem`` index for that
  thread, pass it to every call, and call ``F_release``/``F_decref`` at shutdown, again under a
  lock.  The calling pattern is the same for the stateless functions here, so C code written
  this way stays correct if a stateful function is added later.

Determinism
-----------
CasADi's own header comment is ``This file was automatically generated by CasADi 3.8.2.`` plus
a fixed licence note; it contains no time stamp, path or host name, and the rest of the output is
a deterministic function of the functions and options (checked by regenerating in a fresh
process).  The CasADi version is part of :func:`wmr_symbolic.core.artifacts.inputs_hash`, so the
comment is kept.  The files start with the :func:`wmr_symbolic.core.artifacts.commented_header`.
"""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError, WMRTypeError

__all__ = [
    "CodegenError", "CompileError", "API_SUFFIXES", "FILE_SYMBOLS", "DEFAULT_FLAGS",
    "CASADI_REAL", "CASADI_INT", "generate_c", "expected_symbols", "compile_shared",
    "exported_symbols", "fewer_operations", "count_c_statements", "EXTRA_CASADI_OPTIONS",
]

#: Suffixes of the per-function entry points CasADi 3.8.2 exports (``""`` is the function).
API_SUFFIXES = ("", "_checkout", "_release", "_incref", "_decref", "_n_in", "_n_out",
                "_default_in", "_name_in", "_name_out", "_sparsity_in", "_sparsity_out",
                "_work", "_work_bytes")
#: Per-file entry points, after the symbol prefix.
FILE_SYMBOLS = ("casadi_version", "casadi_int_size", "casadi_real_size")
#: Default compiler flags of :func:`compile_shared`.
DEFAULT_FLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror")
#: Floating-point type of the generated code (the only one :func:`casadi.external` can use).
CASADI_REAL = "double"
#: Integer type of the generated code (the one the Python build of CasADi uses, 8 bytes).
CASADI_INT = "long long int"

SANITIZE_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                   "-fno-omit-frame-pointer", "-g")
_HIDE_FLAGS = ("-fvisibility=hidden", "-DGCC_HASCLASSVISIBILITY")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_DEFAULT_NAME = re.compile(r"^[io][0-9]+$")
_ALLOC = re.compile(r"\b(malloc|calloc|realloc|free|alloca)\s*\(")
_EXPORT = re.compile(r"^CASADI_SYMBOL_EXPORT\s+[^(]*?\b([A-Za-z_][A-Za-z0-9_]*)\s*\(", re.M)
# Mutable file-scope data: "static <type> name" not followed by "const" and not a function.
_STATIC_DATA = re.compile(r"^static\s+(?!const\b)[^(;]*?\b[A-Za-z_][A-Za-z0-9_]*\s*(\[|=|;)",
                          re.M)
_PRAGMA_PUSH = ("#if defined(__GNUC__)\n#pragma GCC diagnostic push\n"
                "#pragma GCC diagnostic ignored \"-Wunused-parameter\"\n#endif\n")
_PRAGMA_POP = "#if defined(__GNUC__)\n#pragma GCC diagnostic pop\n#endif\n"


class CodegenError(RuntimeError):
    """Generated or compiled code violates a contract of the generated C API.

    Raised when CasADi's output does something the generated C API promises not to (dynamic
    allocation, mutable static state, a symbol without the prefix) or when a compiled library
    does not match the functions it should implement (I/O names, sparsity, type sizes; see
    :mod:`wmr_symbolic.engines.cverify`).  It is a
    :class:`RuntimeError`, not an input error: the values given were acceptable, the produced
    artefact is not.
    """


class CompileError(CodegenError):
    """The C compiler (or ``nm``) failed; ``stderr`` holds its diagnostics.

    A :class:`RuntimeError` (through :class:`CodegenError`) rather than a
    :class:`~wmr_symbolic.core.errors.WMRInputError`: a compiler failure is a failure of the tool
    chain or of the generated code, discovered while running, not a bad value passed by the
    user, and code that catches ``ValueError`` for bad input must not swallow it.

    Attributes
    ----------
    command : list of str
        The command that failed.
    returncode : int or None
        Its exit status (``None`` if it could not be started or timed out).
    stderr : str
        The compiler's standard error.
    """

    def __init__(self, message: str, *, command=(), returncode=None, stderr: str = ""):
        self.command = [str(c) for c in command]
        self.returncode = returncode
        self.stderr = stderr
        text = message
        if self.command:
            text += "\ncommand: " + " ".join(self.command)
        if stderr:
            text += "\ncompiler stderr:\n" + stderr.rstrip()
        super().__init__(text)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------

def _casadi():
    import casadi
    return casadi


def _check_prefix(prefix) -> str:
    if not isinstance(prefix, str):
        raise WMRTypeError(f"prefix: expected a str, found {type(prefix).__name__}")
    if not _IDENT.match(prefix) or prefix.startswith("_"):
        raise WMRInputError(f"prefix: expected a C identifier not starting with '_' "
                            f"(e.g. 'wmr_'), found {prefix!r}")
    return prefix


def _casadi_prefix(prefix: str) -> str:
    """CasADi's ``prefix`` option that makes internal symbols start with ``prefix``."""
    return prefix[:-1] if prefix.endswith("_") and len(prefix) > 1 else prefix


def normalize_functions(functions, *, prefix: str | None) -> dict:
    """``{c_name: Function}`` from a dict or a sequence, with names and I/O names checked.

    Parameters
    ----------
    functions : mapping of str to casadi.Function, or sequence of casadi.Function
        A sequence is keyed by ``Function.name()``.
    prefix : str or None
        Required start of every C name (``None``: no requirement).

    Raises
    ------
    WMRTypeError, WMRInputError
        For something that is not a ``casadi.Function``, or a bad or duplicate name.
    """
    ca = _casadi()
    if isinstance(functions, Mapping):
        items = list(functions.items())
    elif isinstance(functions, Sequence) and not isinstance(functions, (str, bytes)):
        items = []
        for i, f in enumerate(functions):
            if not isinstance(f, ca.Function):
                raise WMRTypeError(f"functions[{i}]: expected a casadi.Function, "
                                   f"found {type(f).__name__}")
            items.append((f.name(), f))
    else:
        raise WMRTypeError(f"functions: expected a dict or list of casadi.Function, "
                           f"found {type(functions).__name__}")
    if not items:
        raise WMRInputError("functions: expected at least one function, found none")
    out = {}
    for name, f in items:
        if not isinstance(f, ca.Function):
            raise WMRTypeError(f"functions[{name!r}]: expected a casadi.Function, "
                               f"found {type(f).__name__}")
        if not isinstance(name, str) or not _IDENT.match(name):
            raise WMRInputError(f"functions: expected C identifiers as names, found {name!r}")
        if prefix is not None and not name.startswith(prefix):
            raise WMRInputError(f"functions[{name!r}]: expected a name starting with the symbol "
                                f"prefix {prefix!r}, found {name!r}")
        if name in out:
            raise WMRInputError(f"functions: expected unique names, found {name!r} twice")
        for kind, names in (("input", f.name_in()), ("output", f.name_out())):
            bad = [n for n in names if _DEFAULT_NAME.match(n)]
            if bad:
                raise WMRInputError(f"functions[{name!r}]: expected every {kind} to be named "
                                    f"(name_in/name_out), found default names {bad}")
            if len(set(names)) != len(names):
                raise WMRInputError(f"functions[{name!r}]: expected unique {kind} names, "
                                    f"found {list(names)}")
        if f.name() != name:
            ins = f.mx_in()
            f = ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out())
        out[name] = f
    return out


def _io_entry(name: str, sp) -> dict:
    return {"name": name, "shape": [int(sp.size1()), int(sp.size2())], "nnz": int(sp.nnz()),
            "dense": bool(sp.is_dense())}


def _generated_work(c_body: str, name: str) -> dict:
    """Work sizes the generated ``<name>_work`` reports (parsed from the source)."""
    m = re.search(r"\b" + re.escape(name) + r"_work\(casadi_int \*sz_arg[^{]*\{(.*?)\n\}",
                  c_body, re.S)
    sizes = {}
    if m:
        for key in ("sz_arg", "sz_res", "sz_iw", "sz_w"):
            k = re.search(r"\*" + key + r"\s*=\s*(\d+)\s*;", m.group(1))
            if k:
                sizes[key] = int(k.group(1))
    if len(sizes) != 4:
        raise CodegenError(f"{name}_work: expected the four work sizes in the generated source, "
                           f"found {sizes}")
    return sizes


def _function_entry(name: str, f, c_body: str) -> dict:
    entry = {
        "c_name": name,
        "inputs": [_io_entry(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())],
        "outputs": [_io_entry(f.name_out(i), f.sparsity_out(i)) for i in range(f.n_out())],
    }
    entry.update(_generated_work(c_body, name))
    entry["function_sz"] = {"sz_arg": int(f.sz_arg()), "sz_res": int(f.sz_res()),
                            "sz_iw": int(f.sz_iw()), "sz_w": int(f.sz_w())}
    return entry


def expected_symbols(function_names, *, prefix: str = "wmr_") -> list[str]:
    """The documented exported symbols of a file generated for ``function_names``.

    Parameters
    ----------
    function_names : iterable of str
        C names of the functions (as in the manifest).
    prefix : str
        Symbol prefix given to :func:`generate_c`.

    Returns
    -------
    list of str
        Sorted symbol names: :data:`API_SUFFIXES` for each function and :data:`FILE_SYMBOLS`.
    """
    _check_prefix(prefix)
    names = {prefix + s for s in FILE_SYMBOLS}
    for fn in function_names:
        names.update(fn + s for s in API_SUFFIXES)
    return sorted(names)


def run_tool(cmd, *, what: str, timeout: float = 600.0, env=None) -> subprocess.CompletedProcess:
    """Run a compiler or binary tool and capture its output; failures raise :class:`CompileError`.

    Parameters
    ----------
    cmd : sequence
        The command and its arguments (converted to str).
    what : str
        What is being done, for the messages (``"compiling wmr.c"``).
    timeout : float
        Seconds before the tool is stopped.
    env : dict, optional
        Environment of the process.

    Returns
    -------
    subprocess.CompletedProcess
        With text ``stdout``/``stderr``; the caller checks ``returncode``.

    Raises
    ------
    CompileError
        If the program is not on ``PATH`` or times out.
    """
    args = [str(c) for c in cmd]
    try:
        # own process group: a timeout stops the compiler's children (cc1) too
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env, start_new_session=True)
    except FileNotFoundError as exc:
        raise CompileError(f"{what}: expected the program {cmd[0]!r} on PATH, found none",
                           command=cmd) from exc
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        raise CompileError(f"{what}: timed out after {timeout:g} s", command=cmd,
                           stderr=err or "") from exc
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


# ----------------------------------------------------------------------------------------------
# generation
# ----------------------------------------------------------------------------------------------

#: CasADi code-generation options :func:`generate_c` accepts in ``casadi_options`` (the others
#: are fixed, see the module docstring).
EXTRA_CASADI_OPTIONS = ("avoid_stack", "max_declarations_per_line",
                        "max_initializer_elements_per_line")


def generate_c(functions, *, out_dir, basename: str = "wmr_controller", prefix: str = "wmr_",
               command: str = "wmr codegen", inputs=None, casadi_options=None) -> dict:
    """Generate one C99 source file and header for a set of CasADi functions.

    Writes ``<basename>.c``, ``<basename>.h`` and ``<basename>.json`` (the manifest).  The C
    files start with the :mod:`wmr_symbolic.core.artifacts` header (command and inputs hash) and are
    byte-identical when regenerated from the same functions and inputs.

    Parameters
    ----------
    functions : dict of str to casadi.Function, or list of casadi.Function
        The functions to export.  A dict key is the C name (the function is renamed if it
        differs); for a list the function's own name is used.  Every name must start with
        ``prefix`` and every input and output must be named (no CasADi default ``i0``/``o0``).
        The order given is the order in the file.
    out_dir : path-like or wmr_symbolic.core.artifacts.Stage
        Output folder (written through :func:`wmr_symbolic.core.artifacts.staged_output`, so a
        failure writes nothing), or a stage of a caller's ``staged_output`` to add the files to.
    basename : str
        Base name of the files (a C identifier).
    prefix : str
        Prefix every exported and internal symbol starts with.
    command : str
        Command recorded in the header.
    inputs : JSON-serialisable, optional
        What the functions were built from (parameters, settings); hashed together with the
        options, the function signatures, a SHA-256 of CasADi's generated text and the tool
        versions into ``inputs_sha256``.
    casadi_options : dict, optional
        Further ``casadi.CodeGenerator`` options from :data:`EXTRA_CASADI_OPTIONS` (e.g.
        ``{"avoid_stack": True}``: work variables in ``w`` instead of local variables);
        recorded under ``options``.

    Returns
    -------
    dict
        The manifest (also written as JSON): ``functions`` (per function: ``c_name``,
        ``inputs``/``outputs`` as lists of ``{name, shape, nnz, dense}``, ``sz_arg``,
        ``sz_res``, ``sz_iw``, ``sz_w`` as reported by the generated ``<name>_work`` -- what a
        C caller must allocate, smaller than the in-memory ``Function.sz_*`` for SX code,
        which are recorded under ``function_sz``), ``exported_symbols``, ``files``, ``options``,
        ``prefix``, ``compile_flags_hint``, ``stateless``, ``command`` and ``inputs_sha256``.

    Raises
    ------
    wmr_symbolic.core.errors.WMRInputError, wmr_symbolic.core.errors.WMRTypeError
        Bad names, unnamed I/O, wrong types.
    CodegenError
        The generated code allocates memory, has mutable static state or exports a symbol
        without the prefix.
    wmr_symbolic.core.artifacts.OutputError
        ``out_dir`` is not writable.
    """
    ca = _casadi()
    prefix = _check_prefix(prefix)
    if not isinstance(basename, str) or not _IDENT.match(basename):
        raise WMRInputError(f"basename: expected a C identifier, found {basename!r}")
    if not isinstance(command, str) or not command:
        raise WMRTypeError(f"command: expected a non-empty str, found {command!r}")
    funcs = normalize_functions(functions, prefix=prefix)

    options = {"casadi_real": CASADI_REAL, "casadi_int": CASADI_INT, "with_header": True,
               "with_mem": False, "main": False, "mex": False, "verbose": True,
               "prefix": _casadi_prefix(prefix)}
    if casadi_options is not None:
        if not isinstance(casadi_options, Mapping):
            raise WMRTypeError(f"casadi_options: expected a dict or None, found "
                               f"{type(casadi_options).__name__}")
        bad = sorted(set(casadi_options) - set(EXTRA_CASADI_OPTIONS))
        if bad:
            raise WMRInputError(f"casadi_options: expected keys from {list(EXTRA_CASADI_OPTIONS)}"
                                f", found {bad}")
        options.update(casadi_options)

    with tempfile.TemporaryDirectory(prefix="wmr-codegen-") as tmp:
        cg = ca.CodeGenerator(basename, dict(options))
        for f in funcs.values():
            cg.add(f)
        cg.generate(tmp + os.sep)
        c_body = Path(tmp, basename + ".c").read_text(encoding="utf-8")
        h_body = Path(tmp, basename + ".h").read_text(encoding="utf-8")

    allocs = sorted(set(_ALLOC.findall(c_body)))
    if allocs:
        raise CodegenError(f"{basename}.c: expected no dynamic allocation, found calls to "
                           f"{allocs}")
    statics = [m.group(0).strip() for m in _STATIC_DATA.finditer(c_body)]
    if statics:
        raise CodegenError(f"{basename}.c: expected no mutable static data (stateless, "
                           f"re-entrant code), found {statics[:3]}")
    exported = sorted(set(_EXPORT.findall(c_body)))
    stray = [s for s in exported if not s.startswith(prefix)]
    if stray:
        raise CodegenError(f"{basename}.c: expected every exported symbol to start with "
                           f"{prefix!r}, found {stray}")
    documented = expected_symbols(funcs, prefix=prefix)
    if exported != documented:
        missing = sorted(set(documented) - set(exported))
        extra = sorted(set(exported) - set(documented))
        raise CodegenError(f"{basename}.c: expected the documented entry points, found "
                           f"missing {missing} and undocumented {extra} (CasADi version "
                           f"{ca.__version__} changed its API?)")

    entries = {name: _function_entry(name, f, c_body) for name, f in funcs.items()}
    digest = artifacts.inputs_hash({
        "inputs": inputs, "options": options, "prefix": prefix, "basename": basename,
        "functions": entries,
        "casadi_text_sha256": hashlib.sha256((c_body + h_body).encode()).hexdigest(),
    })
    head = artifacts.commented_header(command, digest, "c")
    c_text = head + _PRAGMA_PUSH + c_body + _PRAGMA_POP
    h_text = head + h_body

    manifest = {
        "command": command,
        "inputs_sha256": digest,
        "generated_by": artifacts.header_text(command, digest)[0],
        "prefix": prefix,
        "options": options,
        "files": {"c": basename + ".c", "h": basename + ".h", "manifest": basename + ".json"},
        "functions": entries,
        "exported_symbols": exported,
        "stateless": True,
        "compile_flags_hint": list(DEFAULT_FLAGS) + ["-fPIC", "-shared", *_HIDE_FLAGS, "-lm"],
    }
    json_text = artifacts.json_text(manifest)

    def write(stage):
        stage.write_text(basename + ".c", c_text)
        stage.write_text(basename + ".h", h_text)
        stage.write_text(basename + ".json", json_text)

    if isinstance(out_dir, artifacts.Stage):
        write(out_dir)
    else:
        with artifacts.staged_output(out_dir) as stage:
            write(stage)
    return manifest


# ----------------------------------------------------------------------------------------------
# fewer operations: rewriting the expression graph of an SX function
# ----------------------------------------------------------------------------------------------

class _Graph:
    """The instruction list of an SX function, with value ids instead of work registers.

    Value ``k`` is the result of instruction ``k``; ``args[k]`` are the value ids it reads,
    ``uses[k]`` how often value ``k`` is read (outputs included), ``const[k]`` the number of a
    finite constant, ``place[k]`` the ``(input, nonzero)`` of an input instruction and the
    ``(output, nonzero)`` of an output instruction.
    """

    def __init__(self, f):
        ca = _casadi()
        n = f.n_instructions()
        self.f = f
        self.op = [int(f.instruction_id(k)) for k in range(n)]
        self.args, self.place, self.const = [], {}, {}
        self.uses = [0] * n
        self.users = [[] for _ in range(n)]
        reg = {}
        for k, op in enumerate(self.op):
            ii = [int(v) for v in f.instruction_input(k)]
            oo = [int(v) for v in f.instruction_output(k)]
            if op == ca.OP_CONST:
                a = []
                v = float(f.instruction_constant(k))
                if v == v and abs(v) != float("inf"):
                    self.const[k] = v
            elif op == ca.OP_INPUT:
                a = []
                self.place[k] = (ii[0], ii[1])
            elif op == ca.OP_OUTPUT:
                a = [reg[ii[0]]]
                self.place[k] = (oo[0], oo[1])
            else:
                a = [reg[r] for r in ii]
            self.args.append(a)
            for v in a:
                self.uses[v] += 1
                self.users[v].append(k)
            if op != ca.OP_OUTPUT:
                reg[oo[0]] = k

    def leaf(self, k, ins):
        """The SX of a constant or input instruction (``None`` for other instructions)."""
        ca = _casadi()
        if self.op[k] == ca.OP_CONST:
            return ca.SX(float(self.f.instruction_constant(k)))
        if self.op[k] == ca.OP_INPUT:
            i, nz = self.place[k]
            return ins[i].nz[nz]
        return None

    @staticmethod
    def apply(op, xs):
        ca = _casadi()
        return ca.SX.unary(op, xs[0]) if len(xs) == 1 else ca.SX.binary(op, xs[0], xs[1])


class _Lin:
    """A linear combination ``c0 + sum_g (sum_b coef_b * b) / d_g`` of graph values.

    ``groups`` maps a denominator (a value id, or ``None`` for no denominator) to the terms
    ``{base key: coefficient}``; the base key ``"1"`` is the constant one inside a group.
    Insertion order is kept, so every rewrite is deterministic.
    """

    ONE = "1"
    __slots__ = ("c0", "groups")

    def __init__(self, c0=0.0, groups=None):
        self.c0 = float(c0)
        self.groups = groups if groups is not None else {}

    @classmethod
    def base(cls, key):
        return cls(0.0, {None: {key: 1.0}})

    def scaled(self, c):
        return _Lin(self.c0 * c, {g: {b: v * c for b, v in t.items()}
                                  for g, t in self.groups.items()})

    def plus(self, other, sign=1.0):
        groups = {g: dict(t) for g, t in self.groups.items()}
        for g, t in other.groups.items():
            tg = groups.setdefault(g, {})
            for b, v in t.items():
                tg[b] = tg.get(b, 0.0) + sign * v
        groups = {g: {b: v for b, v in t.items() if v != 0.0} for g, t in groups.items()}
        return _Lin(self.c0 + sign * other.c0, {g: t for g, t in groups.items() if t})

    def single(self):
        """``(coef, key)`` if this is ``coef * key`` (one term, no constant, no denominator)."""
        if self.c0 == 0.0 and list(self.groups) == [None] and len(self.groups[None]) == 1:
            (key, coef), = self.groups[None].items()
            return coef, key
        return None

    @staticmethod
    def _terms_cost(terms):
        mags = {abs(v) for v in terms.values()}
        if len(terms) > 1 and len(mags) == 1:          # m * (b1 +- b2 ...)
            cost = len(terms) - 1 + (0 if mags == {1.0} else 1)
        else:
            cost = sum(1 for v in terms.values() if abs(v) != 1.0) + len(terms) - 1
        if all(v < 0 for v in terms.values()):
            cost += 1                                   # a negation
        return cost

    def cost(self):
        """Operations needed to evaluate the combination from its bases."""
        cost = max(0, len(self.groups) - 1) + (1 if self.c0 != 0.0 else 0)
        for g, t in self.groups.items():
            cost += self._terms_cost(t) + (0 if g is None else 1)
        return cost

    def build(self, get, divide):
        """The SX of the combination; ``get(key)`` gives a base, ``divide(num, d)`` divides."""
        ca = _casadi()

        def term(b):
            return ca.SX(1.0) if b == self.ONE else get(b)

        total = None
        for g, terms in self.groups.items():
            items = list(terms.items())
            mags = {abs(v) for _, v in items}
            s = None
            if len(items) > 1 and len(mags) == 1:
                m = mags.pop()
                pos = [b for b, v in items if v > 0]
                neg = [b for b, v in items if v < 0]
                sign = 1.0
                if not pos:
                    pos, neg, sign = neg, [], -1.0
                for b in pos:
                    s = term(b) if s is None else s + term(b)
                for b in neg:
                    s = s - term(b)
                if m != 1.0:
                    s = (sign * m) * s
                elif sign < 0:
                    s = -s
            else:
                for b, v in sorted(items, key=lambda it: 0 if it[1] > 0 else 1):
                    t = term(b) if abs(v) == 1.0 else v * term(b)
                    neg = v == -1.0
                    if s is None:
                        s = -t if neg else t
                    else:
                        s = s - t if neg else s + t
            if g is not None:
                s = divide(s, g)
            total = s if total is None else total + s
        if total is None:
            return ca.SX(self.c0)
        return total + self.c0 if self.c0 != 0.0 else total


def _fold_linear(g: _Graph, ins, *, reciprocal_of=frozenset(), divisions=None) -> list:
    """Outputs of ``g`` with linear combinations collected (see :func:`fewer_operations`).

    ``reciprocal_of``: denominators divided by as ``num * (1/d)`` with one shared ``1/d``;
    ``divisions``: a dict that receives the number of divisions built per denominator.
    """
    ca = _casadi()
    sx, best, deep, inv = {}, {}, {}, {}
    synthetic = iter(range(1 << 62))

    def get(key):
        if key not in sx:
            sx[key] = best[key].build(get, divide)
        return sx[key]

    def divide(num, d):
        if divisions is not None:
            divisions[d] = divisions.get(d, 0) + 1
        if d not in reciprocal_of:
            return num / get(d)
        if d not in inv:
            inv[d] = ca.SX.unary(ca.OP_INV, get(d))
        # with simplification on, CasADi turns x * (1/d) back into x / d
        old = ca.GlobalOptions.getSimplificationOnTheFly()
        ca.GlobalOptions.setSimplificationOnTheFly(False)
        try:
            return ca.SX.binary(ca.OP_MUL, num, inv[d])
        finally:
            ca.GlobalOptions.setSimplificationOnTheFly(old)

    def pending(v):
        """Operations still needed if the single-use value ``v`` is used as a base."""
        return best[v].cost() if (v in best and g.uses[v] == 1 and v not in sx) else 0

    def options(v):
        """``(form, extra cost)`` ways of reading value ``v`` in a parent combination."""
        if v in g.const:
            return [(_Lin(g.const[v]), 0)]
        opts = []
        if v in best:
            opts.append((best[v], 0))
            if deep[v] is not best[v]:
                opts.append((deep[v], 0))
        opts.append((_Lin.base(v), pending(v)))
        return opts

    def deep_of(v):
        if v in g.const:
            return _Lin(g.const[v])
        if v in deep and (g.uses[v] == 1 or deep[v].single() is not None):
            return deep[v]
        return _Lin.base(v)

    def cheapest(cands):
        out = None
        for c, form in cands:
            if out is None or c < out[0]:
                out = (c, form)
        return out[1]

    outs = [ca.SX.zeros(g.f.sparsity_out(j)) for j in range(g.f.n_out())]
    for k, op in enumerate(g.op):
        a = g.args[k]
        leaf = g.leaf(k, ins)
        if leaf is not None:
            sx[k] = leaf
            continue
        if op == ca.OP_OUTPUT:
            j, nz = g.place[k]
            outs[j].nz[nz] = get(a[0])
            continue
        form = dform = None
        if op in (ca.OP_ADD, ca.OP_SUB):
            sgn = 1.0 if op == ca.OP_ADD else -1.0
            dform = deep_of(a[0]).plus(deep_of(a[1]), sgn)
            cands = [(dform.cost(), dform)]
            for f0, e0 in options(a[0]):
                for f1, e1 in options(a[1]):
                    fm = f0.plus(f1, sgn)
                    cands.append((fm.cost() + e0 + e1, fm))
            form = cheapest(cands)
        elif op in (ca.OP_NEG, ca.OP_TWICE) or (
                op in (ca.OP_MUL, ca.OP_DIV) and a[1] in g.const and g.const[a[1]] != 0.0) or (
                op == ca.OP_MUL and a[0] in g.const):
            if op == ca.OP_NEG:
                c, v = -1.0, a[0]
            elif op == ca.OP_TWICE:
                c, v = 2.0, a[0]
            elif op == ca.OP_DIV:
                c, v = 1.0 / g.const[a[1]], a[0]
            elif a[0] in g.const:
                c, v = g.const[a[0]], a[1]
            else:
                c, v = g.const[a[1]], a[0]
            dform = deep_of(v).scaled(c)
            form = cheapest([(fm.scaled(c).cost() + e, fm.scaled(c)) for fm, e in options(v)])
        elif op == ca.OP_DIV and a[1] not in g.const:
            cands = []
            for fm, e in options(a[0]):
                if set(fm.groups) <= {None}:
                    terms = dict(fm.groups.get(None, {}))
                    if fm.c0 != 0.0:
                        terms[_Lin.ONE] = fm.c0
                    grouped = _Lin(0.0, {a[1]: terms})
                    cands.append((grouped.cost() + e, grouped))
            form = dform = cheapest(cands)
        elif op in (ca.OP_MUL, ca.OP_SQ) and not any(v in g.const for v in a):
            # constants out of products: (c x) y -> c (x y), sq(c x) -> c^2 sq(x)
            parts = []
            for v in a:
                p = None
                for fm in ((best[v], deep[v]) if v in best else ()):
                    s = fm.single()
                    if s is not None and s[0] != 1.0:
                        p = s
                        break
                parts.append(p)
            if any(p is not None for p in parts):
                coef, keys = 1.0, []
                for v, p in zip(a, parts):
                    keys.append(v if p is None else p[1])
                    coef *= 1.0 if p is None else p[0]
                if op == ca.OP_SQ:
                    coef *= coef
                plain = 1 + sum(pending(v) for v in a)
                pulled = 1 + (abs(coef) != 1.0) + sum(pending(v) for v, p in zip(a, parts)
                                                      if p is None)
                if pulled <= plain:
                    key = ("p", next(synthetic))
                    sx[key] = _Graph.apply(op, [get(b) for b in keys])
                    form = dform = _Lin(0.0, {None: {key: coef}})
        if form is not None:
            best[k], deep[k] = form, (dform if dform is not None else form)
            if g.uses[k] != 1:
                get(k)
            continue
        sx[k] = _Graph.apply(op, [get(v) for v in a])
    return outs


def _reassociate_products(g: _Graph, ins) -> list:
    """Outputs of ``g`` with product chains flattened and shared factors multiplied first."""
    ca = _casadi()
    prod = {}
    for k, op in enumerate(g.op):
        if op != ca.OP_MUL:
            continue
        coef, factors = 1.0, []
        for v in g.args[k]:
            if v in g.const:
                coef *= g.const[v]
            elif v in prod and g.uses[v] == 1:
                coef *= prod[v][0]
                factors += prod[v][1]
            else:
                factors.append(v)
        prod[k] = (coef, factors)
    roots = [k for k in prod if not (g.uses[k] == 1 and g.op[g.users[k][0]] == ca.OP_MUL)]
    count, with_coef = {}, {}
    for k in roots:
        for v in set(prod[k][1]):
            count[v] = count.get(v, 0) + 1
            with_coef[(prod[k][0], v)] = with_coef.get((prod[k][0], v), 0) + 1
    root_set = set(roots)
    sx = {}
    outs = [ca.SX.zeros(g.f.sparsity_out(j)) for j in range(g.f.n_out())]
    for k, op in enumerate(g.op):
        a = g.args[k]
        leaf = g.leaf(k, ins)
        if leaf is not None:
            sx[k] = leaf
        elif op == ca.OP_OUTPUT:
            j, nz = g.place[k]
            outs[j].nz[nz] = sx[a[0]]
        elif k in prod:
            if k not in root_set:
                continue                    # part of the chain of its single user
            coef, factors = prod[k]
            order = sorted(factors, key=lambda v: (-count.get(v, 0), v))
            # the constant goes with the most shared factor if other products share both,
            # else in front of the first factor of this product alone
            e, placed = None, coef == 1.0
            if not placed and order and with_coef.get((coef, order[0]), 0) >= 2:
                e, placed = coef * sx[order[0]], True
                order = order[1:]
            for v in order:
                if not placed and count.get(v, 0) <= 1:
                    e = ca.SX(coef) if e is None else coef * e
                    placed = True
                e = sx[v] if e is None else e * sx[v]
            if not placed:
                e = ca.SX(coef) if e is None else coef * e
            sx[k] = e
        else:
            sx[k] = _Graph.apply(op, [sx[v] for v in a])
    return outs


_POLY_TERMS = 32   # largest sum of products expanded by _factor_sums


def _factor_sums(g: _Graph, ins) -> list:
    """Outputs of ``g`` with sums of products expanded and refactored (greedy Horner).

    A node built from single-use sums, differences, scalings and products is written as a
    polynomial ``{factors: coef}`` in the values it reads (at most :data:`_POLY_TERMS` terms;
    larger ones stay as they are), and rebuilt by taking out the factor shared by most terms,
    recursively; every sub-polynomial is scaled to a leading coefficient 1 and built once, so
    that equal sub-sums of different outputs (``x_i * Q`` for ten entries ``i``) share ``Q``.
    """
    ca = _casadi()
    linear = {ca.OP_ADD: 1.0, ca.OP_SUB: -1.0}

    def mul(p, q):
        out = {}
        for f1, c1 in p.items():
            for f2, c2 in q.items():
                f = tuple(sorted(f1 + f2))
                out[f] = out.get(f, 0.0) + c1 * c2
        return {f: c for f, c in out.items() if c != 0.0}

    def add(p, q, sign):
        out = dict(p)
        for f, c in q.items():
            out[f] = out.get(f, 0.0) + sign * c
        return {f: c for f, c in out.items() if c != 0.0}

    poly, absorbed = {}, set()
    for k, op in enumerate(g.op):
        a, used = g.args[k], []

        def read(v, used=used):
            if v in g.const:
                return {(): g.const[v]}
            if v in poly and g.uses[v] == 1:
                used.append(v)
                return poly[v]
            return {(v,): 1.0}

        def plain(v):
            return {(): g.const[v]} if v in g.const else {(v,): 1.0}

        if op in linear:
            p = add(read(a[0]), read(a[1]), linear[op])
        elif op in (ca.OP_NEG, ca.OP_TWICE):
            c = -1.0 if op == ca.OP_NEG else 2.0
            p = {t: c * v for t, v in read(a[0]).items()}
        elif op == ca.OP_DIV and a[1] in g.const and g.const[a[1]] != 0.0:
            p = {t: v / g.const[a[1]] for t, v in read(a[0]).items()}
        elif op == ca.OP_MUL:
            p0, p1 = read(a[0]), read(a[1])
            if len(p0) * len(p1) > _POLY_TERMS:
                used.clear()
                p0, p1 = plain(a[0]), plain(a[1])
            p = mul(p0, p1)
        elif op == ca.OP_SQ:
            p0 = read(a[0])
            if len(p0) != 1:
                used.clear()
                p0 = plain(a[0])
            p = mul(p0, p0)
        else:
            continue
        if len(p) <= _POLY_TERMS:
            poly[k] = p
            absorbed.update(used)

    sx, memo = {}, {}

    def monomial(factors):
        e = None
        for v in factors:
            e = sx[v] if e is None else e * sx[v]
        return e

    def build(p):
        if not p:
            return ca.SX(0.0)
        items = sorted(p.items())
        lead = items[0][1]
        key = tuple((t, c / lead) for t, c in items)
        if key not in memo:
            memo[key] = build_monic({t: c for t, c in key})
        e = memo[key]
        return e if lead == 1.0 else (-e if lead == -1.0 else lead * e)

    def build_monic(q):
        count = {}
        for t in q:
            for v in set(t):
                count[v] = count.get(v, 0) + 1
        best = None
        for v, c in sorted(count.items()):
            if c >= 2 and (best is None or c > best[1]):
                best = (v, c)
        if best is None:
            e = None
            for t, c in sorted(q.items(), key=lambda it: (it[1] < 0, it[0])):
                term = ca.SX(c) if not t else (monomial(t) if abs(c) == 1.0
                                               else c * monomial(t))
                if e is None:
                    e = -term if c == -1.0 and t else term
                else:
                    e = e - term if c == -1.0 and t else e + term
            return e
        inside, rest = {}, {}
        for t, c in q.items():
            if best[0] in t:
                rem = list(t)
                rem.remove(best[0])
                inside[tuple(rem)] = c
            else:
                rest[t] = c
        e = sx[best[0]] * build(inside)
        return e + build(rest) if rest else e

    outs = [ca.SX.zeros(g.f.sparsity_out(j)) for j in range(g.f.n_out())]
    for k, op in enumerate(g.op):
        a = g.args[k]
        leaf = g.leaf(k, ins)
        if leaf is not None:
            sx[k] = leaf
        elif op == ca.OP_OUTPUT:
            j, nz = g.place[k]
            outs[j].nz[nz] = sx[a[0]]
        elif k in poly:
            if k not in absorbed:
                sx[k] = build(poly[k])
        else:
            sx[k] = _Graph.apply(op, [sx[v] for v in a])
    return outs


def _function_like(f, outs, name):
    """A CSE'd SX function with the inputs and I/O names of ``f`` and outputs ``outs``."""
    ca = _casadi()
    old = ca.GlobalOptions.getSimplificationOnTheFly()
    ca.GlobalOptions.setSimplificationOnTheFly(False)   # keep the shared reciprocals
    try:
        return ca.Function(name, f.sx_in(), outs, f.name_in(), f.name_out(), {"cse": True})
    finally:
        ca.GlobalOptions.setSimplificationOnTheFly(old)


def fewer_operations(f, *, name: str | None = None):
    """An SX function that computes the same outputs with fewer operations.

    The generated C code of an SX function is one statement per instruction of its expression
    graph, so the graph is rewritten before generation (CasADi's ``cse`` only merges *identical*
    subexpressions; a graph built from a symbolic model with numeric parameters substituted is
    full of chains such as ``0.15*x + 0.50625*x + 0.03375*x`` that ``cse`` cannot see).
    Three rewrites, each a pure function of the instruction list (deterministic):

    1. **Linear combinations** (sums, differences, negations, scalings and divisions by
       constants) are collected per subexpression: ``c1*x + c2*x -> (c1 + c2)*x``, constants
       summed, ``a/d + b/d -> (a + b)/d``, constants taken out of products ``(c*x)*y ->
       c*(x*y)``.  A node is rewritten only where a small cost model (operations of the
       combination plus those of the subexpressions it absorbs) does not grow; a subexpression
       used more than once is kept as it is and shared.
    2. **Products** whose intermediate results are used once are flattened, and their factors
       multiplied in the order "shared by most products first", so that the common sub-products
       are computed once (e.g. ``c*sigma_i*r*e`` for ten entries ``i`` -> one ``c*r*e``).
    3. **Sums of products** are expanded (up to 32 terms) and refactored by taking out the
       factor shared by most terms, recursively (greedy Horner); each sub-sum is scaled to a
       leading coefficient 1 and built once, so ``x_i * Q`` for ten outputs ``i`` share ``Q``.

    Pass 1 runs after each of the others (they move constants next to each other), a
    denominator divided by more than once becomes one reciprocal ``1/d`` and multiplications,
    and a group of passes is kept only if the instruction count does not grow.

    The result has the inputs, outputs, I/O names and sparsity of ``f`` and is built with
    ``cse``.  Its values equal those of ``f`` **to rounding, not bitwise** (sums and products
    are formed in a different order, ``x/c`` becomes ``x*(1/c)``, ``a*b + a*c`` becomes
    ``a*(b + c)``): both are double-precision evaluations of the same expression, with rounding
    errors of the same size (for the WMR controller step both are within 1e-16 .. 3e-13 of a
    40-digit evaluation; a badly conditioned graph has large rounding errors in either form).  A
    term whose coefficients cancel exactly is dropped, so an infinite input can give ``0`` where
    ``f`` gives ``NaN``.  The C code generated from the result reproduces the result itself (not
    ``f``) to rounding, as for any function.

    Parameters
    ----------
    f : casadi.Function
        An SX function (``SXFunction``) without free variables.
    name : str, optional
        Name of the result (default: ``f.name()``).

    Returns
    -------
    casadi.Function
        SX function with ``n_instructions()`` at most that of ``f`` rebuilt with ``cse`` (that
        function itself if no rewrite helps).

    Notes
    -----
    CasADi simplifies ``x * (1/d)`` to ``x / d`` on the fly; the shared reciprocals are built
    with ``casadi.GlobalOptions.setSimplificationOnTheFly(False)`` for a moment, a process-wide
    switch, so do not build CasADi expressions in another thread while this runs.
    """
    ca = _casadi()
    if not isinstance(f, ca.Function):
        raise WMRTypeError(f"f: expected a casadi.Function, found {type(f).__name__}")
    if not f.is_a("SXFunction"):
        raise WMRInputError(f"f: expected an SX function (SXFunction), found {f.class_name()} "
                            f"{f.name()!r}")
    if f.has_free():
        raise WMRInputError(f"f: expected no free variables, found {f.free_sx()}")
    if name is None:
        name = f.name()
    elif not isinstance(name, str) or not _IDENT.match(name):
        raise WMRInputError(f"name: expected a C identifier, found {name!r}")
    def fold(h):
        graph, counts = _Graph(h), {}
        _fold_linear(graph, h.sx_in(), divisions=counts)       # dry run: count divisions
        shared = frozenset(d for d, c in counts.items() if c > 1)
        return _function_like(f, _fold_linear(graph, h.sx_in(), reciprocal_of=shared), name)

    def reassociate(h):
        return _function_like(f, _reassociate_products(_Graph(h), h.sx_in()), name)

    def factor(h):
        return _function_like(f, _factor_sums(_Graph(h), h.sx_in()), name)

    # the passes are heuristics: a pass (with the folding after it) is kept only if the graph
    # does not grow, and the result is never longer than the graph given (with cse)
    ins = f.sx_in()
    out = ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out(), {"cse": True})
    for passes in ((fold, reassociate, fold), (factor, fold), (reassociate, fold)):
        h = out
        for rewrite in passes:
            h = rewrite(h)
        if h.n_instructions() <= out.n_instructions():
            out = h
    return out


def count_c_statements(c_text: str, function: str) -> int:
    """Assignments ``aNN=...;`` (``w[NN]=...;`` with ``avoid_stack``) in the generated body of
    one function (operations in C).

    ``function`` is the public name in ``c_text`` (e.g. ``wmr_controller_step``); its body is
    the static ``casadi_fN`` it forwards to.  Counts what the compiler gets, so it shows that
    an option such as ``cse`` or :func:`fewer_operations` reached the generated code.

    Returns
    -------
    int
        Number of ``a<number>=`` / ``w[<number>]=`` statements (constants, input reads and
        operations).
    """
    m = re.search(r"\b" + re.escape(function) + r"\(const casadi_real\*\* arg[^{]*\{\s*"
                  r"return (casadi_f\d+)\(", c_text)
    if not m:
        raise WMRInputError(f"function: expected {function!r} in the generated C text, "
                            f"found no such entry point")
    body = re.search(r"static int " + m.group(1) + r"\(.*?\n\}\n", c_text, re.S)
    if not body:
        raise CodegenError(f"{function}: expected the body of {m.group(1)}, found none")
    return len(re.findall(r"^\s*(?:a\d+|w\[\d+\])=", body.group(0), re.M))


# ----------------------------------------------------------------------------------------------
# compilation and symbols
# ----------------------------------------------------------------------------------------------

def compile_shared(c_file, *, out_dir, flags=DEFAULT_FLAGS, sanitize: bool = False,
                   optimize: str = "-O2", hide_internal: bool = True, compiler: str = "cc",
                   extra_sources=(), timeout: float = 600.0) -> Path:
    """Compile a generated C file into a shared object with the system compiler.

    Runs ``cc <flags> <optimize> -fPIC -shared [-fvisibility=hidden -DGCC_HASCLASSVISIBILITY]
    [sanitizer flags] -o <out_dir>/<stem>[_asan].so <c_file> -lm``.  The library is written to a
    temporary name and renamed on success, so a failed build leaves nothing behind.

    Parameters
    ----------
    c_file : path-like
        The C source (e.g. from :func:`generate_c`).
    out_dir : path-like
        Folder for the shared object (created if needed).
    flags : sequence of str
        Warning/standard flags; the default treats every warning as an error.
    sanitize : bool
        Add ``-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
        -g`` and name the result ``<stem>_asan.so``.  Such a library links against the ASan
        runtime and **cannot be loaded into an uninstrumented Python** (ASan aborts with "ASan
        runtime does not come first in initial library list" unless ``libasan`` is preloaded with
        ``LD_PRELOAD``).  Use it to check that the code builds with the sanitizers; to *run* the
        code under them use :func:`~wmr_symbolic.engines.cverify.sanitizer_check`, which links a
        C driver executable.
    optimize : str
        Optimisation flag (``-O2``; the C99 mode keeps ``-ffp-contract=off``, so results match
        CasADi's virtual machine to rounding).
    hide_internal : bool
        Export only the documented entry points (see the module docstring).
    compiler : str
        The C compiler command.
    extra_sources : sequence of path-like
        Further C files to compile into the same library.
    timeout : float
        Seconds before the compiler is killed.

    Returns
    -------
    pathlib.Path
        Path of the shared object.

    Raises
    ------
    CompileError
        The compiler is missing, failed or timed out; the message carries its stderr.
    """
    c_path = Path(c_file)
    if not c_path.is_file():
        raise WMRInputError(f"c_file: expected an existing C file, found {str(c_path)!r}")
    if isinstance(flags, str) or not all(isinstance(f, str) for f in flags):
        raise WMRTypeError(f"flags: expected a sequence of str, found {flags!r}")
    out = artifacts.check_writable(out_dir)
    target = out / (c_path.stem + ("_asan" if sanitize else "") + ".so")
    fd, tmp_name = tempfile.mkstemp(prefix=".wmr-build-", suffix=".so", dir=out)
    os.close(fd)
    cmd = [compiler, *flags, *([optimize] if optimize else []), "-fPIC", "-shared",
           *(_HIDE_FLAGS if hide_internal else ()), *(SANITIZE_FLAGS if sanitize else ()),
           "-o", tmp_name, str(c_path), *(str(s) for s in extra_sources), "-lm"]
    try:
        r = run_tool(cmd, what=f"compiling {c_path.name}", timeout=timeout)
        if r.returncode != 0:
            raise CompileError(f"compiling {c_path.name}: expected exit status 0, found "
                               f"{r.returncode}", command=cmd, returncode=r.returncode,
                               stderr=r.stderr)
        os.replace(tmp_name, target)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return target


def exported_symbols(path, *, kinds: str = "T") -> list[str]:
    """Global defined symbols of a shared object or object file, listed with ``nm``.

    Parameters
    ----------
    path : path-like
        A ``.so`` or ``.o`` file.
    kinds : str
        ``nm`` symbol types to keep (``"T"``: global text, i.e. functions).

    Returns
    -------
    list of str
        Sorted symbol names.  For a shared object built with ``hide_internal=True`` these are
        exactly the documented entry points; for an object file, hidden symbols are still
        global, so the internal ``<prefix>*`` helpers appear too.

    Raises
    ------
    CompileError
        ``nm`` is missing or fails.
    """
    p = Path(path)
    if not p.is_file():
        raise WMRInputError(f"path: expected an existing object or library, found {str(p)!r}")
    cmd = ["nm", "-g", "--defined-only", "-P", str(p)]
    r = run_tool(cmd, what=f"listing the symbols of {p.name}", timeout=120)
    if r.returncode != 0 and "no symbols" not in r.stderr:
        raise CompileError(f"nm {p.name}: expected exit status 0, found {r.returncode}",
                           command=cmd, returncode=r.returncode, stderr=r.stderr)
    names = set()
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1] in kinds:
            names.add(parts[0])
    return sorted(names)

