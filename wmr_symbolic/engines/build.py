"""Building and loading C libraries of CasADi functions.

Everything that runs the system C compiler (or ``nm``) goes through :func:`run_compiler`: one
process group per run (a timeout also stops ``cc1``), and a missing program, a timeout or a
non-zero exit status is a :class:`CompileError` carrying the command and the compiler's stderr;
there is no fallback.  On top of it:

* :func:`c_source` -- CasADi's C for a set of Functions (one file, no header);
* :func:`compile_shared` -- a generated C file into a shared object (the C export);
* :func:`exported_symbols` -- the global symbols of a shared object (``nm``);
* :func:`compiled_library` -- Functions into a library in a private temporary folder;
* :func:`load_library`, :func:`compile_function` -- Functions compiled and loaded with
  ``casadi.external``, through a :class:`~wmr_symbolic.core.cache.BuildCache`;
* :func:`load_source` -- the same for a C text written by hand or post-processed (e.g. a
  double-precision wrapper around single-precision code), several functions of one library.

The build cache
---------------
A library is named by :func:`library_key`: the SHA-256 of its C, the flags, the compiler and
its version and the CasADi version.  :func:`load_library` asks the build cache it is given (or,
for None, this process's build cache without a folder,
:func:`~wmr_symbolic.core.cache.as_build_cache`) in this order: its in-process memo (a function loaded before), its folder
(``<folder>/lib/<stem>_<key>.so``, used only when the SHA-256 recorded beside it matches its
bytes), else it compiles.  With a folder the library is compiled in a private folder beside its
place, its hash stored and both renamed into place, under a lock that makes a second process
asking for the same library wait for the first one's compilation; a truncated or edited library
is a miss (one warning naming it) and is compiled again and replaced, never loaded.  Without a
folder it is compiled in a temporary folder that is removed as soon as it is loaded.  Either
way the loaded Function is remembered, so one process compiles the same C once.

This module is used instead of CasADi's ``jit`` option, which in CasADi 3.8.2 leaves the
generated C of an ``nlpsol`` in the working directory and warns when it fails to remove it.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.cache import as_build_cache
from wmr_symbolic.core.errors import WMRError, WMRInputError, WMRTypeError

__all__ = ["CodegenError", "CompileError", "DEFAULT_FLAGS", "SANITIZE_FLAGS", "HIDE_FLAGS",
           "run_tool", "run_compiler", "compiler_version", "c_source", "library_key",
           "compile_shared", "exported_symbols", "compiled_library", "load_library",
           "compile_function", "load_source"]

#: Default warning and standard flags of :func:`compile_shared` (every warning is an error).
DEFAULT_FLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror")
#: AddressSanitizer and UBSan, stopping at the first report.
SANITIZE_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                  "-fno-omit-frame-pointer", "-g")
#: Export only the entry points CasADi marks with ``CASADI_SYMBOL_EXPORT``.
HIDE_FLAGS = ("-fvisibility=hidden", "-DGCC_HASCLASSVISIBILITY")
#: Version of the library layout in the build cache; part of :func:`library_key`.
_LAYOUT = 2


class CodegenError(WMRError, RuntimeError):
    """Generated or compiled code violates a contract of the generated C API.

    Raised when CasADi's output does something the generated C API promises not to (dynamic
    allocation, mutable static state, a symbol without the prefix) or when a compiled library
    does not match the functions it should implement (I/O names, sparsity, type sizes; see
    :mod:`wmr_symbolic.engines.cverify`).  It is a
    :class:`RuntimeError`, not an input error: the values given were acceptable, the produced
    artefact is not.
    """


class CompileError(CodegenError):
    """The C compiler (or ``nm``, or a built program) failed; ``stderr`` holds its diagnostics.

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
# running the tools
# ----------------------------------------------------------------------------------------------

def run_tool(cmd, *, what: str, timeout: float = 600.0, env=None) -> subprocess.CompletedProcess:
    """Run a compiler or binary tool and capture its output; the caller checks its exit status.

    Parameters
    ----------
    cmd : sequence
        The command and its arguments (converted to str).
    what : str
        What is being done, for the messages (``"compiling wmr.c"``).
    timeout : float
        Seconds before the tool (with its process group) is stopped.
    env : dict, optional
        Environment of the process.

    Returns
    -------
    subprocess.CompletedProcess
        With text ``stdout``/``stderr``.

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


def run_compiler(cmd, *, what: str, timeout: float = 600.0,
                 env=None) -> subprocess.CompletedProcess:
    """Run the compiler (or another build tool, or a built program) and check it succeeded.

    Parameters
    ----------
    cmd, what, timeout, env
        As in :func:`run_tool`.

    Returns
    -------
    subprocess.CompletedProcess
        Of a run with exit status 0.

    Raises
    ------
    CompileError
        The program is missing, timed out or exited with another status (``"<what>: expected
        exit status 0, found <status>"``, with the command and its stderr).
    """
    r = run_tool(cmd, what=what, timeout=timeout, env=env)
    if r.returncode != 0:
        raise CompileError(f"{what}: expected exit status 0, found {r.returncode}", command=cmd,
                           returncode=r.returncode, stderr=r.stderr)
    return r


@functools.cache
def compiler_version(compiler: str) -> str:
    """The first lines ``compiler --version`` prints (asked once per process)."""
    r = run_tool([compiler, "--version"], what=f"asking {compiler} its version", timeout=60)
    return r.stdout.strip()


# ----------------------------------------------------------------------------------------------
# shared objects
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
        The C source (e.g. from :func:`wmr_symbolic.engines.codegen.generate_c`).
    out_dir : path-like
        Folder for the shared object (created if needed).
    flags : sequence of str
        Warning/standard flags; the default treats every warning as an error.
    sanitize : bool
        Add :data:`SANITIZE_FLAGS` and name the result ``<stem>_asan.so``.  Such a library links
        against the ASan runtime and **cannot be loaded into an uninstrumented Python** (ASan
        aborts with "ASan runtime does not come first in initial library list" unless
        ``libasan`` is preloaded with ``LD_PRELOAD``).  Use it to check that the code builds
        with the sanitizers; to *run* the code under them use
        :func:`~wmr_symbolic.engines.cverify.sanitizer_check`, which links a C driver executable.
    optimize : str
        Optimisation flag (``-O2``; the C99 mode keeps ``-ffp-contract=off``, so results match
        CasADi's virtual machine to rounding).
    hide_internal : bool
        Export only the documented entry points (:data:`HIDE_FLAGS`).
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
           *(HIDE_FLAGS if hide_internal else ()), *(SANITIZE_FLAGS if sanitize else ()),
           "-o", tmp_name, str(c_path), *(str(s) for s in extra_sources), "-lm"]
    try:
        run_compiler(cmd, what=f"compiling {c_path.name}", timeout=timeout)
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
    try:
        out = run_compiler(["nm", "-g", "--defined-only", "-P", str(p)],
                           what=f"listing the symbols of {p.name}", timeout=120).stdout
    except CompileError as exc:
        if exc.returncode is None or "no symbols" not in exc.stderr:
            raise
        out = ""
    names = set()
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1] in kinds:
            names.add(parts[0])
    return sorted(names)


# ----------------------------------------------------------------------------------------------
# libraries of CasADi functions
# ----------------------------------------------------------------------------------------------

def c_source(functions, *, name: str) -> str:
    """CasADi's C for ``functions`` as one file ``<name>.c`` without a header."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    return gen.dump()


def library_key(src: str, flags, compiler: str) -> str:
    """SHA-256 of what a compiled library depends on: its C, the flags, the compiler and its
    version, the CasADi version (and the layout of the build cache)."""
    return hashlib.sha256(json.dumps([src, list(flags), compiler, compiler_version(compiler),
                                      ca.__version__, _LAYOUT]).encode()).hexdigest()


def _compile_library(c_file, lib, *, compiler: str, flags, timeout: float) -> None:
    """Compile ``c_file`` into the shared library ``lib`` (``-fPIC -shared ... -lm``)."""
    run_compiler([compiler, *flags, "-fPIC", "-shared", c_file, "-o", lib, "-lm"],
                 what=f"compiling {os.path.basename(c_file)}", timeout=timeout)


@contextlib.contextmanager
def compiled_library(functions, *, name: str, compiler: str = "cc", flags=("-O2",),
                     timeout: float = 600.0):
    """Generate C for CasADi Functions and compile it into a shared library (context manager).

    The C file and the library are written to a private temporary folder that is removed when
    the ``with`` block ends (load the library inside it: a loaded library stays usable after its
    file is removed).  Nothing is written to the working directory.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Functions to generate (their names become the exported symbols).
    name : str
        Stem of the C file and of the library (a C identifier).
    compiler : str
        The C compiler command.
    flags : sequence of str
        Compiler flags besides ``-fPIC -shared``.
    timeout : float
        Seconds before the compiler (with its subprocesses) is stopped.

    Yields
    ------
    str
        Path of the shared library.

    Raises
    ------
    CompileError
        The compiler is missing or failed (its stderr is in the message); there is no fallback.
    """
    folder = tempfile.mkdtemp(prefix=f"{name}_")
    try:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        c_file = gen.generate(folder + os.sep)  # with CasADi's file comment, unlike c_source
        lib = os.path.join(folder, f"{name}.so")
        _compile_library(c_file, lib, compiler=compiler, flags=flags, timeout=timeout)
        yield lib
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def load_library(functions, *, name: str, flags=("-O2",), build_cache=None,
                 compiler: str = "cc") -> ca.Function:
    """``casadi.external`` of ``functions[0]`` from a compiled library of ``functions``.

    ``casadi.external`` finds the other functions of the library by name (CasADi's convention
    for derivatives: ``jac_<name>``, ``adj1_<name>``).  See the module docstring for where the
    library comes from.

    Parameters
    ----------
    functions : sequence of casadi.Function
        The function to load first, then any others the library must hold.
    name : str
        Stem of the C file and of the library (a C identifier).
    flags : sequence of str
        Compiler flags besides ``-fPIC -shared``.
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Where the library is kept and remembered (a result cache: its build cache); default:
        this process's build cache without a folder.
    compiler : str
        The C compiler command.

    Returns
    -------
    casadi.Function

    Raises
    ------
    CompileError
        No working C compiler (also when the library is already at hand: the same error
        everywhere).
    """
    first = functions[0].name()
    return load_source(c_source(functions, name=name), names=[first], name=name, flags=flags,
                       build_cache=build_cache, compiler=compiler)[first]


def _compile_in(folder, src: str, *, name: str, flags: tuple, compiler: str) -> str:
    """Write ``src`` to ``folder/<name>.c`` and compile it to ``folder/<name>.so`` (its path)."""
    c_file = os.path.join(folder, f"{name}.c")
    with open(c_file, "w", encoding="utf-8") as fh:
        fh.write(src)
    out = os.path.join(folder, f"{name}.so")
    _compile_library(c_file, out, compiler=compiler, flags=flags, timeout=600.0)
    return out


def _compile_into(cache, lib: Path, src: str, *, name: str, flags: tuple, compiler: str) -> None:
    """Compile ``src`` in a private folder beside ``lib`` and store it there (hash first)."""
    tmp = tempfile.mkdtemp(prefix=f".{name}_", dir=lib.parent)
    try:
        cache.store_file(_compile_in(tmp, src, name=name, flags=flags, compiler=compiler), lib)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def compile_function(f: ca.Function, *, name: str | None = None, flags=("-O2",),
                     build_cache=None, compiler: str = "cc") -> ca.Function:
    """Compile one CasADi Function to C and return the loaded compiled Function.

    Parameters
    ----------
    f : casadi.Function
        The Function; the compiled one has the same name, I/O names and sparsity.
    name : str, optional
        Stem of the library (default ``f.name()``).
    flags : sequence of str
        Compiler flags (default ``-O2``).
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Keep the library in its folder and load it from there when the same function is
        compiled again (a design loop recompiles the same closed loops every run); without
        one the library lives in a temporary folder, removed at once, and the loaded Function
        is reused when the same C is compiled again in this process (:func:`load_library`).
    compiler : str
        The C compiler command.

    Returns
    -------
    casadi.Function
        ``casadi.external`` of the compiled code.

    Raises
    ------
    CompileError
        No working C compiler.
    """
    return load_library([f], name=name or f.name(), flags=flags, build_cache=build_cache,
                        compiler=compiler)


def load_source(src: str, *, names, name: str, flags=("-O2",), build_cache=None,
                compiler: str = "cc") -> dict:
    """``casadi.external`` of the functions ``names`` of the C text ``src``, through the cache.

    The one path from C text to loaded functions: :func:`load_library` calls it with CasADi's
    output for a set of Functions; any other C file must define CasADi's external API for
    each name (``<name>``, ``<name>_n_in``, ``<name>_sparsity_in`` ...).  The library is named
    by :func:`library_key` of ``src``.

    Parameters
    ----------
    src : str
        The C text (one translation unit, no include of a local file).
    names : sequence of str
        The functions to load.
    name : str
        Stem of the C file and of the library (a C identifier).
    flags : sequence of str
        Compiler flags besides ``-fPIC -shared``.
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
    compiler : str

    Returns
    -------
    dict of str to casadi.Function
        ``{name: function}`` in the order of ``names``.

    Raises
    ------
    CompileError
        No working C compiler, or the compiler rejects ``src``.
    """
    if not isinstance(src, str):
        raise WMRTypeError(f"src: expected a str, found {type(src).__name__}")
    names = tuple(names)
    if not names or not all(isinstance(n, str) and n for n in names):
        raise WMRInputError(f"names: expected a non-empty sequence of function names, found "
                            f"{names!r}")
    cache = as_build_cache(build_cache)
    flags = tuple(flags)
    if shutil.which(compiler) is None:  # the same error as a compilation would raise
        run_compiler([compiler, "--version"], what=f"compiling {name}.c", timeout=60.0)
    key = library_key(src, flags, compiler)
    loaded = cache.recall(key)
    if loaded is not None:
        return dict(loaded)
    if cache.folder is None:
        folder = tempfile.mkdtemp(prefix=f"{name}_")
        try:
            lib = _compile_in(folder, src, name=name, flags=flags, compiler=compiler)
            loaded = {n: ca.external(n, lib) for n in names}
        finally:
            shutil.rmtree(folder, ignore_errors=True)
    else:
        lib = cache.path("lib", f"{name}_{key[:40]}.so")
        if not cache.checked_file(lib):
            with cache.lock("lib", lib.stem, what="a library"):
                if not cache.checked_file(lib, warn=False):  # not built by another process
                    _compile_into(cache, lib, src, name=name, flags=flags, compiler=compiler)
        loaded = {n: ca.external(n, str(lib)) for n in names}
    cache.remember(key, tuple(loaded.items()))
    return loaded
