"""Folders of computed results and of build products, keyed by a hash of what determines them.

Two objects, passed explicitly (there is no global cache):

* :class:`ResultCache` -- long, deterministic computations whose inputs rarely change between
  runs of a design loop (the optimal cost ``J*`` of a benchmark problem does not depend on the
  ADP gains being tuned) are stored there and reused when exactly the same computation is asked
  for again.  The CLI creates one for ``--cache DIR`` (default ``.wmr_cache``).
* :class:`BuildCache` -- build products: compiled libraries
  (:mod:`wmr_symbolic.engines.build` compiles, loads and memoises them through it), the derived
  model and the rewritten controller graphs.  It owns the folder, the lock that makes a second
  process wait for the first one's build, the content check of every entry and the in-process
  memo of loaded libraries.  ``BuildCache()`` (no folder) keeps nothing on disk: libraries are
  compiled in a temporary folder, removed at once, and remembered in this process only.

A result cache carries the build cache its computations use (:attr:`ResultCache.build`: by
default the build cache of the same folder), so the ``cache=`` parameter of a study also decides
where its libraries go; a function that only builds takes ``build_cache=`` (a
:class:`BuildCache`, or a :class:`ResultCache`, meaning its build cache;
:func:`as_build_cache`).  Without either, the process's temporary build cache is used.

The environment variable ``WMR_BUILD_CACHE`` (:data:`BUILD_CACHE_ENV`) names a build cache
shared by every process that has it, like ``ccache``'s ``CCACHE_DIR``.  Only the ``wmr`` entry
point reads it, once (:func:`build_cache_from_environment` of ``os.environ`` in
:mod:`wmr_symbolic.cli`); the commands pass the object down (:func:`cache_from_arguments`,
:func:`build_cache_from_arguments`) and worker processes receive it pickled (a build cache
pickles as its folder).  Library code never reads the variable.  Every build product is
content-addressed (a library by the SHA-256 of its C, flags and compiler; the model by the
source that derives it), so a result never depends on where it was built.

Entries
-------
A result is one JSON file ``<folder>/<kind>/<key>.json`` holding its inputs, its value and the
SHA-256 of both; the key is the SHA-256 of a canonical JSON text of the *inputs*, which the
caller makes complete (the serialised CasADi model, every numerical setting, the initial state
to the last bit, the CasADi version and a hash of the source of the code that computes it,
:func:`source_hash`).  A library ``<folder>/lib/<stem>_<key>.so`` has the SHA-256 of its bytes
beside it (``.so.sha256``).  Every entry is written to a temporary file in the same folder and
renamed into place (``os.replace``), so a reader never sees a partial entry, and is checked
before it is used: an entry that does not parse, whose hash does not match or that was stored
for other inputs is a miss -- one :class:`CorruptEntryWarning` naming the file, the value is
computed again and the entry replaced.  (A truncated library loaded with ``casadi.external``
would crash the process with a bus error.)  A reused value is the stored one bit for bit (floats
round-trip exactly through JSON), so a run that reuses an entry writes the same reports as a run
that computes it.  Delete a folder to empty it.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

from wmr_symbolic.core.errors import WMRInputError, WMRTypeError

__all__ = ["CacheError", "CorruptEntryWarning", "ResultCache", "BuildCache", "as_build_cache",
           "check_cache", "source_hash", "source_closure", "DEFAULT_CACHE_DIR", "BUILD_CACHE_ENV",
           "build_cache_from_environment", "exclusive_lock", "tree_source_hash",
           "add_cache_arguments", "cache_from_arguments", "build_cache_from_arguments"]

#: Folder of the CLI's cache, relative to the working directory (git-ignored).
DEFAULT_CACHE_DIR = ".wmr_cache"

#: Environment variable naming a build cache folder shared by processes; read by the ``wmr``
#: entry point only (:func:`build_cache_from_environment`).
BUILD_CACHE_ENV = "WMR_BUILD_CACHE"

#: Version of the entry layout: an entry of another layout is a miss (without a warning).
SCHEMA = 2

#: Loaded libraries a build cache remembers (a long sweep of distinct loops keeps the latest).
MEMO_SIZE = 64


class CacheError(WMRInputError):
    """A cache folder cannot be used (not a folder, not writable)."""


class CorruptEntryWarning(RuntimeWarning):
    """A cache entry was truncated, edited or stored for other inputs; it is computed again."""


def _corrupt(path, why: str) -> None:
    warnings.warn(f"cache entry {str(path)!r}: {why}; computing it again and replacing it",
                  CorruptEntryWarning, stacklevel=4)


def check_cache(value, name: str):
    """``value`` if it is a :class:`ResultCache` or None, else :class:`WMRTypeError` naming
    ``name`` (the parameter)."""
    if value is not None and not isinstance(value, ResultCache):
        raise WMRTypeError(f"{name}: expected a ResultCache or None, found {type(value).__name__}")
    return value


_TEMPORARY: list = []  # the build cache without a folder of this process (its memo)


def as_build_cache(value, name: str = "build_cache") -> "BuildCache":
    """The :class:`BuildCache` that ``value`` means: itself, the build cache of a
    :class:`ResultCache` (:attr:`ResultCache.build`), or for None this process's build cache
    without a folder (compiles in temporary folders, remembers in memory).

    Raises
    ------
    WMRTypeError
        ``value`` is none of these; names ``name`` (the parameter).
    """
    if isinstance(value, BuildCache):
        return value
    if isinstance(value, ResultCache):
        return value.build
    if value is None:
        if not _TEMPORARY:
            _TEMPORARY.append(BuildCache())
        return _TEMPORARY[0]
    raise WMRTypeError(f"{name}: expected a BuildCache, a ResultCache or None, found "
                       f"{type(value).__name__}")


def build_cache_from_environment(environ) -> "BuildCache | None":
    """The :class:`BuildCache` of the folder named by ``environ[WMR_BUILD_CACHE]``, or None when
    the variable is unset or empty.  Called once by the ``wmr`` entry point with ``os.environ``.

    Raises
    ------
    CacheError
        The variable names a file, not a folder.
    """
    folder = environ.get(BUILD_CACHE_ENV, "")
    if not folder:
        return None
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise CacheError(f"{BUILD_CACHE_ENV}: expected a folder, found the file {folder!r}")
    return BuildCache(folder)


@contextlib.contextmanager
def exclusive_lock(path, *, what: str, folder=None):
    """An exclusive ``flock`` on the file ``path`` (created, with its folder) while the block
    runs, so that a second process that builds the same entry waits for the first instead of
    repeating it.  No lock where the platform has no ``fcntl`` (then parallel processes may
    build it twice; the entries are written atomically either way).

    Raises
    ------
    CacheError
        The folder or the lock file cannot be written: names ``folder`` (default: the folder
        of ``path``) and ``what`` was to be written there.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(path, "a")
    except OSError as exc:
        where = path.parent if folder is None else folder
        raise CacheError(f"cache folder {str(where)!r}: cannot write {what} "
                         f"({exc.strerror or exc})") from None
    with fh:
        try:
            import fcntl
        except ImportError:  # not POSIX
            yield
            return
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


_IMPORTS: dict = {}  # (path, mtime_ns, size, package) -> imported names (a memo of the parse)


def _package_imports(path: Path, package: str) -> list[str]:
    """Names of the modules of ``package`` that the source file ``path`` imports (also inside
    functions), in the order they appear; parsed again only when the file changed."""
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size, package)
    if key not in _IMPORTS:
        _IMPORTS[key] = _parse_imports(path, package)
    return _IMPORTS[key]


def _parse_imports(path: Path, package: str) -> list[str]:
    import ast
    names = []
    for node in ast.walk(ast.parse(path.read_bytes(), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
            names += [f"{node.module}.{a.name}" for a in node.names]
    return [n for n in names if n == package or n.startswith(package + ".")]


def source_closure(*modules) -> list[Path]:
    """Source files of ``modules`` and of every module of their package they import,
    transitively (imports inside functions included), in a fixed order.

    A cache key built from these files changes with any edit of the code that computes the
    entry, also of a helper module split out later, without a hand-kept list of modules."""
    import importlib.util
    files, seen = [], set()
    todo = []
    for mod in modules:
        path = getattr(mod, "__file__", None)
        if path is None:
            raise WMRTypeError(f"modules: expected modules with a source file, found {mod!r}")
        todo.append((Path(path), mod.__name__.split(".")[0]))
    while todo:
        path, package = todo.pop(0)
        if path in seen:
            continue
        seen.add(path)
        files.append(path)
        for name in _package_imports(path, package):
            try:
                spec = importlib.util.find_spec(name)
            except (ImportError, ValueError):  # "pkg.mod.attr": an attribute, not a module
                continue
            if spec is not None and spec.origin and spec.origin.endswith(".py"):
                todo.append((Path(spec.origin), package))
    return files


def source_hash(*modules) -> str:
    """SHA-256 of the source files of ``modules`` (module objects) and of the modules of their
    package they import, transitively (:func:`source_closure`), with their names."""
    h = hashlib.sha256()
    for path in source_closure(*modules):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def tree_source_hash(package) -> str:
    """SHA-256 of every ``.py`` file under the folder of ``package`` (a package module), with
    their relative paths, in sorted order: changes with any edit of the package's code."""
    path = getattr(package, "__file__", None)
    if path is None or Path(path).name != "__init__.py":
        raise WMRTypeError(f"package: expected a package module, found {package!r}")
    root = Path(path).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()


def _canonical(inputs) -> str:
    try:
        return json.dumps(inputs, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"inputs: expected JSON-serialisable finite values, found an error: "
                           f"{exc}") from None


def _check_folder(folder, what: str = "cache folder") -> Path:
    if not isinstance(folder, (str, os.PathLike)):
        raise WMRTypeError(f"folder: expected a path, found {type(folder).__name__}")
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise CacheError(f"{what} {str(folder)!r}: expected a folder, found a file")
    return folder


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _replace_text(path: Path, body: str, *, folder: Path) -> None:
    """Write ``body`` to ``path`` through a temporary file of its folder and ``os.replace``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp_", suffix=path.suffix)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(body)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError as exc:
        raise CacheError(f"cache folder {str(folder)!r}: cannot write an entry "
                         f"({exc.strerror or exc})") from None


class _Entries:
    """JSON entries ``<folder>/<kind>/<key>.json`` with their content hash (the common part of
    :class:`ResultCache` and :class:`BuildCache`)."""

    folder: Path | None

    @staticmethod
    def key(inputs: dict) -> str:
        """SHA-256 (hex) of the canonical JSON of ``inputs``."""
        return _sha256(_canonical(inputs))

    def _path(self, kind: str, key: str) -> Path:
        if not (isinstance(kind, str) and kind.isidentifier()):
            raise WMRTypeError(f"kind: expected an identifier, found {kind!r}")
        return self.folder / kind / f"{key}.json"

    def get(self, kind: str, inputs: dict, *, warn: bool = True):
        """The stored value for ``inputs``, or None (counted as a hit or a miss).

        An entry that is not valid JSON, whose content hash does not match or that was stored
        for other inputs than its name says is a miss, with one :class:`CorruptEntryWarning`
        naming the file unless not ``warn`` (the caller computes the value again and
        :meth:`put` replaces it); an entry of an older layout is a miss without a warning.
        """
        text = _canonical(inputs)
        if self.folder is None:
            self.misses += 1
            return None
        path = self._path(kind, _sha256(text))
        try:
            raw = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            self.misses += 1
            return None
        value = self._checked(path, raw, text, warn)
        if value is None:
            self.misses += 1
            return None
        self.hits += 1
        return value[0]

    @staticmethod
    def _checked(path, raw: str, text: str, warn: bool):
        """``(value,)`` of a sound entry, else None (with a warning unless an older layout)."""
        def corrupt(why):
            if warn:
                _corrupt(path, why)

        try:
            entry = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            entry = None
        if not (isinstance(entry, dict) and "value" in entry and "inputs" in entry):
            corrupt("expected a JSON entry, found a truncated or malformed file")
            return None
        if entry.get("schema") != SCHEMA:
            return None
        try:
            stored = _canonical(entry["inputs"])
            digest = _sha256(_canonical({"inputs": entry["inputs"], "value": entry["value"]}))
        except WMRTypeError:
            stored, digest = None, None
        if stored != text:
            corrupt("expected the inputs its name says, found other inputs")
            return None
        if digest != entry.get("sha256"):
            corrupt("expected the content hash it records, found another")
            return None
        return (entry["value"],)

    def put(self, kind: str, inputs: dict, value):
        """Store ``value`` (JSON-serialisable, finite) for ``inputs`` (replacing an entry there
        atomically); returns the file (None without a folder: nothing is stored)."""
        digest = _sha256(_canonical({"inputs": inputs, "value": value}))
        if self.folder is None:
            return None
        path = self._path(kind, self.key(inputs))
        body = json.dumps({"schema": SCHEMA, "kind": kind, "inputs": inputs, "value": value,
                           "sha256": digest}, sort_keys=True, indent=1, allow_nan=False)
        _replace_text(path, body, folder=self.folder)
        return path


class ResultCache(_Entries):
    """Results stored as JSON files in ``folder``, keyed by the hash of their inputs.

    Parameters
    ----------
    folder : str or os.PathLike
        Created if missing (with its parents).
    build : BuildCache, optional
        Where the computations given this cache keep their build products (default: the build
        cache of ``folder``; the CLI gives the one of ``$WMR_BUILD_CACHE`` when that is set).

    Attributes
    ----------
    hits, misses : int
        Entries reused and entries not found, counted by :meth:`get` (this object only).
    build : BuildCache
    """

    def __init__(self, folder, *, build=None):
        self.folder = _check_folder(folder)
        if build is not None and not isinstance(build, BuildCache):
            raise WMRTypeError(f"build: expected a BuildCache or None, found "
                               f"{type(build).__name__}")
        self._build = build
        self.hits = 0
        self.misses = 0

    @property
    def build(self) -> "BuildCache":
        """The build cache of this cache's computations."""
        if self._build is None:
            self._build = BuildCache(self.folder)
        return self._build

    def __repr__(self):
        return f"ResultCache({str(self.folder)!r})"

    def __reduce__(self):  # workers get a cache of the same folders with fresh counters
        return (_result_cache, (str(self.folder), self._build))


def _result_cache(folder, build):
    return ResultCache(folder, build=build)


class BuildCache(_Entries):
    """Build products (compiled libraries, the derived model, rewritten graphs) in ``folder``.

    It owns where a product is kept, the lock that makes a second process wait for the first
    one's build (:meth:`lock`), the check of every entry before it is used (:meth:`get` for
    JSON entries, :meth:`checked_file` for files) and the in-process memo of loaded libraries
    (:meth:`recall`, :meth:`remember`).  :mod:`wmr_symbolic.engines.build` compiles and loads
    through it.  It pickles as its folder (a worker gets an empty memo).

    Parameters
    ----------
    folder : str or os.PathLike, optional
        Created when the first product is stored.  Without one nothing is kept on disk
        (:meth:`get` misses, :meth:`put` stores nothing, libraries are compiled in temporary
        folders); only the memo remembers.

    Attributes
    ----------
    folder : pathlib.Path or None
    hits, misses : int
        JSON entries reused and not found (this object only).
    """

    def __init__(self, folder=None):
        self.folder = None if folder is None else _check_folder(folder, "build cache folder")
        self.hits = 0
        self.misses = 0
        self._memo = collections.OrderedDict()

    def __repr__(self):
        return f"BuildCache({None if self.folder is None else str(self.folder)!r})"

    def __reduce__(self):  # absolute: a worker may run in another working directory
        return (BuildCache, (self._id(),))

    def _id(self):
        return None if self.folder is None else os.path.abspath(self.folder)

    def __eq__(self, other):
        if not isinstance(other, BuildCache):
            return NotImplemented
        return self._id() == other._id() and (self.folder is not None or self is other)

    def __hash__(self):
        return hash(self._id())

    # --------------------------------------------------------------------- files and locks
    def path(self, kind: str, name: str) -> Path:
        """``<folder>/<kind>/<name>`` (only with a folder)."""
        if self.folder is None:
            raise WMRTypeError("path: expected a BuildCache with a folder, found one without")
        return self.folder / kind / name

    @contextlib.contextmanager
    def lock(self, kind: str, name: str, *, what: str):
        """An exclusive lock ``<folder>/<kind>/.<name>.lock`` while the block runs
        (:func:`exclusive_lock`); nothing without a folder."""
        if self.folder is None:
            yield
            return
        with exclusive_lock(self.folder / kind / f".{name}.lock", what=what,
                            folder=self.folder):
            yield

    def checked_file(self, path, *, warn: bool = True) -> bool:
        """Whether ``path`` exists and its bytes have the SHA-256 recorded beside it
        (``<path>.sha256``).  A file that is there but does not match (truncated, edited, or
        without its hash) is not used: one :class:`CorruptEntryWarning` naming it (unless not
        ``warn``), and the caller builds it again and stores it (:meth:`store_file`)."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return False
        try:
            recorded = Path(str(path) + ".sha256").read_text(encoding="utf-8").strip()
        except (FileNotFoundError, UnicodeDecodeError):
            recorded = None
        if recorded == hashlib.sha256(data).hexdigest():
            return True
        if warn:
            _corrupt(path, "expected the SHA-256 recorded beside it, found "
                           + ("none" if recorded is None else "another (truncated or edited)"))
        return False

    def store_file(self, built, path) -> None:
        """Move the file ``built`` to ``path`` (same file system), its SHA-256 first beside it;
        both by ``os.replace``, so a reader sees the old or the new file, never a partial one."""
        path = Path(path)
        digest = hashlib.sha256(Path(built).read_bytes()).hexdigest()
        _replace_text(Path(str(path) + ".sha256"), digest + "\n", folder=self.folder)
        try:
            os.replace(built, path)
        except OSError as exc:
            raise CacheError(f"cache folder {str(self.folder)!r}: cannot write an entry "
                             f"({exc.strerror or exc})") from None

    # --------------------------------------------------------------------- in-process memo
    def recall(self, key: str):
        """The object remembered for ``key`` in this process (a loaded library), or None."""
        if key in self._memo:
            self._memo.move_to_end(key)
            return self._memo[key]
        return None

    def remember(self, key: str, value) -> None:
        """Remember ``value`` for ``key`` (the latest :data:`MEMO_SIZE` are kept)."""
        self._memo[key] = value
        self._memo.move_to_end(key)
        if len(self._memo) > MEMO_SIZE:
            self._memo.popitem(last=False)


def add_cache_arguments(parser, *, what: str) -> None:
    """``--cache DIR`` (default :data:`DEFAULT_CACHE_DIR`) and ``--no-cache`` of a command;
    ``what`` says what the command keeps there."""
    parser.add_argument("--cache", metavar="DIR", default=DEFAULT_CACHE_DIR,
                        help=f"keep {what} here and reuse what an earlier run with the same inputs "
                             f"and code stored (default: {DEFAULT_CACHE_DIR}; the outputs do not "
                             "depend on it)")
    parser.add_argument("--no-cache", action="store_true",
                        help="compute everything, store nothing")


def cache_from_arguments(args):
    """The :class:`ResultCache` of ``--cache`` (checked: a folder that can be written), or None
    with ``--no-cache``.  Its build cache is ``args.build_cache`` (the one of
    ``$WMR_BUILD_CACHE``, set by the ``wmr`` entry point) when that is set, else its own."""
    if args.no_cache:
        return None
    from wmr_symbolic.core.artifacts import probe_writable
    cache = ResultCache(args.cache, build=getattr(args, "build_cache", None))
    probe_writable(args.cache)
    return cache


def build_cache_from_arguments(args):
    """The :class:`BuildCache` of a command: ``args.build_cache`` (``$WMR_BUILD_CACHE``, set by
    the ``wmr`` entry point) if set, else the one of ``--cache``, else None (``--no-cache``).
    ``--cache`` is checked like :func:`cache_from_arguments` either way."""
    cache = None if getattr(args, "no_cache", True) else cache_from_arguments(args)
    if cache is not None:
        return cache.build
    return getattr(args, "build_cache", None)
