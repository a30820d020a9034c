"""Generic C code generation and compilation of CasADi functions.

This module turns a set of named :class:`casadi.Function` objects into **one** C99 source file
plus header and JSON manifest (:func:`generate_c`, documented symbols :func:`expected_symbols`),
compiles it with the system C compiler (:func:`compile_shared`) and lists the symbols a shared
object exports (:func:`exported_symbols`).  :func:`count_c_statements` counts what reaches the
generated C body; rewriting an SX function's expression graph to fewer operations before
generation is :func:`wmr_symbolic.engines.sxrewrite.fewer_operations`.  Checking the compiled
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
  variables in ``w`` instead of local variables (slower for the WMR controller step);
  ``unroll_args`` is not offered, it adds an ``F_unrolled`` entry point per function.
* ``cse`` (an option of each SX function, not of the generator) does reach the generated code:
  one C statement per instruction.  GCC at ``-O2`` already merges the same common
  subexpressions in C, so ``cse`` alone does not make the WMR controller step faster
  (882 -> 574 statements); :func:`~wmr_symbolic.engines.sxrewrite.fewer_operations` does (350
  statements; the timings of both are a benchmark, ``wmr bench``).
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
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError, WMRTypeError
from wmr_symbolic.engines.build import (  # the compile layer (its home is engines.build)
    DEFAULT_FLAGS,
    HIDE_FLAGS,
    CodegenError,
    CompileError,
    compile_shared,
    exported_symbols,
)

__all__ = [
    "CodegenError", "CompileError", "API_SUFFIXES", "FILE_SYMBOLS", "DEFAULT_FLAGS",
    "CASADI_REAL", "CASADI_INT", "generate_c", "expected_symbols", "compile_shared",
    "exported_symbols", "count_c_statements", "EXTRA_CASADI_OPTIONS", "PRECISIONS",
]

#: Suffixes of the per-function entry points CasADi 3.8.2 exports (``""`` is the function).
API_SUFFIXES = ("", "_checkout", "_release", "_incref", "_decref", "_n_in", "_n_out",
                "_default_in", "_name_in", "_name_out", "_sparsity_in", "_sparsity_out",
                "_work", "_work_bytes")
#: Per-file entry points, after the symbol prefix.
FILE_SYMBOLS = ("casadi_version", "casadi_int_size", "casadi_real_size")
#: Floating-point type of the generated code (the only one :func:`casadi.external` can use).
CASADI_REAL = "double"
#: Integer type of the generated code (the one the Python build of CasADi uses, 8 bytes).
CASADI_INT = "long long int"
#: ``casadi_real`` and ``casadi_int`` of each precision of :func:`generate_c`: ``"double"``
#: is what :func:`casadi.external` loads; ``"single"`` is for FPUs without double precision
#: (float data, float math functions and literals, :mod:`wmr_symbolic.engines.cfloat`) with
#: 32-bit integers (CasADi's sparsity patterns and work sizes fit in ``int``); a single-precision
#: library is called through :mod:`ctypes` (``casadi.external`` cannot load it).
PRECISIONS = {"double": (CASADI_REAL, CASADI_INT), "single": ("float", "int")}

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


# ----------------------------------------------------------------------------------------------
# generation
# ----------------------------------------------------------------------------------------------

#: CasADi code-generation options :func:`generate_c` accepts in ``casadi_options`` (the others
#: are fixed, see the module docstring).
EXTRA_CASADI_OPTIONS = ("avoid_stack", "max_declarations_per_line",
                        "max_initializer_elements_per_line")


def generate_c(functions, *, out_dir, basename: str = "wmr_controller", prefix: str = "wmr_",
               command: str = "wmr codegen", inputs=None, casadi_options=None,
               precision: str = "double", floors=None) -> dict:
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
    precision : {"double", "single"}
        Floating-point type of the code (:data:`PRECISIONS`).  ``"single"``: float data and
        32-bit ``casadi_int``, the text rewritten by
        :func:`wmr_symbolic.engines.cfloat.single_precision_text` (float math functions and
        literals); recorded in the manifest as ``precision``.
    floors : dict of float to float, optional
        For ``"single"``: double constants of the graph that do not exist in float and their
        single-precision values (:func:`~wmr_symbolic.engines.cfloat.single_precision_text`).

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

    if precision not in PRECISIONS:
        raise WMRInputError(f"precision: expected one of {list(PRECISIONS)}, found {precision!r}")
    if floors is not None and precision != "single":
        raise WMRInputError(f"floors: expected None for precision {precision!r}, found {floors!r}")
    real, integer = PRECISIONS[precision]
    options = {"casadi_real": real, "casadi_int": integer, "with_header": True,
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
    single = None
    if precision == "single":
        from wmr_symbolic.engines.cfloat import single_precision_text
        c_body, single = single_precision_text(c_body, floors=floors)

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
    hashed = {
        "inputs": inputs, "options": options, "prefix": prefix, "basename": basename,
        "functions": entries,
        "casadi_text_sha256": hashlib.sha256((c_body + h_body).encode()).hexdigest(),
    }
    if single is not None:   # (the double hash stays what it was before precisions existed)
        hashed["precision"] = precision
    digest = artifacts.inputs_hash(hashed)
    head = artifacts.commented_header(command, digest, "c")
    c_text = head + _PRAGMA_PUSH + c_body + _PRAGMA_POP
    h_text = head + h_body

    manifest = {
        "command": command,
        "inputs_sha256": digest,
        "generated_by": artifacts.header_text(command, digest)[0],
        "prefix": prefix,
        "precision": precision,
        "options": options,
        "files": {"c": basename + ".c", "h": basename + ".h", "manifest": basename + ".json"},
        "functions": entries,
        "exported_symbols": exported,
        "stateless": True,
        "compile_flags_hint": list(DEFAULT_FLAGS) + ["-fPIC", "-shared", *HIDE_FLAGS, "-lm"],
    }
    if single is not None:
        manifest["single_precision"] = {"math_functions": dict(sorted(single["functions"].items())),
                                        "float_literals": single["literals"],
                                        "floors": single["floors"]}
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
# generated text
# ----------------------------------------------------------------------------------------------

def count_c_statements(c_text: str, function: str) -> int:
    """Assignments ``aNN=...;`` (``w[NN]=...;`` with ``avoid_stack``) in the generated body of
    one function (operations in C).

    ``function`` is the public name in ``c_text`` (e.g. ``wmr_controller_step``); its body is
    the static ``casadi_fN`` it forwards to.  Counts what the compiler gets, so it shows that
    an option such as ``cse`` or :func:`~wmr_symbolic.engines.sxrewrite.fewer_operations`
    reached the generated code.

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
