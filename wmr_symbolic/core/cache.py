"""A folder of computed results, keyed by a hash of everything that determines them.

Long, deterministic computations whose inputs rarely change between runs of a design loop (the
optimal cost ``J*`` of a benchmark problem does not depend on the ADP gains being tuned) are
stored in a :class:`ResultCache` and reused when exactly the same computation is asked for
again.  The key of an entry is the SHA-256 of a canonical JSON text of its *inputs*, which the
caller makes complete: the serialised CasADi model, every numerical setting, the initial state
to the last bit, the CasADi version and a hash of the source files of the code that computes
the result (:func:`source_hash`), so that editing that code invalidates its entries.

An entry is one JSON file ``<folder>/<kind>/<key>.json`` holding the inputs and the value.  It
is written to a temporary file in the same folder and renamed into place, so a reader never sees
a partial entry, and parallel workers that compute the same entry write the same content.  A
reused value is the stored one bit for bit (floats round-trip exactly through JSON), so a run
that reuses an entry writes the same reports as a run that computes it.

The cache is explicit: a :class:`ResultCache` is passed to the functions that use it (the CLI
creates one for ``--cache DIR``, default ``.wmr_cache``); there is no global cache of results.
Delete the folder to empty it.

Build products are the one exception (:data:`BUILD_CACHE_ENV`): when the environment variable
``WMR_BUILD_CACHE`` names a folder, the compiled libraries and the derived model that a function
would otherwise build in a temporary folder are kept there and shared by every process that has
the variable, like ``ccache``'s ``CCACHE_DIR``.  Both are content-addressed (a library by the
SHA-256 of its C, flags and compiler; the model by the source that derives it), so a result
never depends on whether the variable is set; the test suite sets it for its session so that
its processes compile each library once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path

from wmr_symbolic.core.errors import WMRInputError, WMRTypeError

__all__ = ["CacheError", "ResultCache", "check_cache", "source_hash", "DEFAULT_CACHE_DIR",
           "BUILD_CACHE_ENV", "build_cache_from_environment", "build_caches", "exclusive_lock",
           "tree_source_hash",
           "add_cache_arguments", "cache_from_arguments"]

#: Folder of the CLI's cache, relative to the working directory (git-ignored).
DEFAULT_CACHE_DIR = ".wmr_cache"

#: Environment variable naming a folder for build products (compiled libraries, the derived
#: model) shared by processes; used only where no :class:`ResultCache` is passed.
BUILD_CACHE_ENV = "WMR_BUILD_CACHE"

#: Version of the entry layout; part of every key.
SCHEMA = 1


class CacheError(WMRInputError):
    """A cache folder or entry cannot be used (not a folder, not writable, or malformed)."""


def check_cache(value, name: str):
    """``value`` if it is a :class:`ResultCache` or None, else :class:`WMRTypeError` naming
    ``name`` (the parameter)."""
    if value is not None and not isinstance(value, ResultCache):
        raise WMRTypeError(f"{name}: expected a ResultCache or None, found {type(value).__name__}")
    return value


def build_cache_from_environment():
    """The :class:`ResultCache` of the folder named by ``$WMR_BUILD_CACHE``, or None when the
    variable is unset or empty.

    Raises
    ------
    CacheError
        The variable names a file, not a folder.
    """
    folder = os.environ.get(BUILD_CACHE_ENV, "")
    if not folder:
        return None
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise CacheError(f"{BUILD_CACHE_ENV}: expected a folder, found the file {folder!r}")
    return ResultCache(folder)


def build_caches(cache, name: str = "cache") -> list:
    """Where a build product goes: ``[cache, build cache of the environment]`` without the
    missing ones and without the second when it is the same folder as the first.

    The first entry is where the caller looks it up and keeps it; a second one (only with both
    a ``cache`` and ``$WMR_BUILD_CACHE``) is shared by every process that has the variable, so
    the product is built there once and copied into the first.  ``name`` is the parameter
    named when ``cache`` is not a :class:`ResultCache`."""
    first = check_cache(cache, name)
    env = build_cache_from_environment()
    if first is None:
        return [] if env is None else [env]
    if env is None or env.folder.resolve() == first.folder.resolve():
        return [first]
    return [first, env]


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


def source_hash(*modules) -> str:
    """SHA-256 of the source files of ``modules`` (module objects), in the given order."""
    h = hashlib.sha256()
    for mod in modules:
        path = getattr(mod, "__file__", None)
        if path is None:
            raise WMRTypeError(f"modules: expected modules with a source file, found {mod!r}")
        h.update(Path(path).read_bytes())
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


class ResultCache:
    """Results stored as JSON files in ``folder``, keyed by the hash of their inputs.

    Parameters
    ----------
    folder : str or os.PathLike
        Created if missing (with its parents).

    Attributes
    ----------
    hits, misses : int
        Entries reused and entries not found, counted by :meth:`get` (this object only).
    """

    def __init__(self, folder):
        if not isinstance(folder, (str, os.PathLike)):
            raise WMRTypeError(f"folder: expected a path, found {type(folder).__name__}")
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise CacheError(f"cache folder {str(self.folder)!r}: expected a folder, found a file")
        self.hits = 0
        self.misses = 0

    def __repr__(self):
        return f"ResultCache({str(self.folder)!r})"

    def __reduce__(self):  # workers get a cache of the same folder with fresh counters
        return (ResultCache, (str(self.folder),))

    @staticmethod
    def key(inputs: dict) -> str:
        """SHA-256 (hex) of the canonical JSON of ``inputs``."""
        return hashlib.sha256(_canonical(inputs).encode()).hexdigest()

    def _path(self, kind: str, key: str) -> Path:
        if not (isinstance(kind, str) and kind.isidentifier()):
            raise WMRTypeError(f"kind: expected an identifier, found {kind!r}")
        return self.folder / kind / f"{key}.json"

    def get(self, kind: str, inputs: dict):
        """The stored value for ``inputs``, or None (counted as a hit or a miss).

        Raises
        ------
        CacheError
            The entry exists but is not valid JSON of this layout, or was stored for other
            inputs (delete it, or the folder, to recompute).
        """
        text = _canonical(inputs)
        path = self._path(kind, hashlib.sha256(text.encode()).hexdigest())
        try:
            raw = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            self.misses += 1
            return None
        try:
            entry = json.loads(raw)
            ok = isinstance(entry, dict) and entry.get("schema") == SCHEMA and "value" in entry
        except json.JSONDecodeError:
            ok = False
        if not ok:
            raise CacheError(f"cache entry {str(path)!r}: expected a JSON entry of schema "
                             f"{SCHEMA}, found something else; delete it to recompute")
        if _canonical(entry.get("inputs")) != text:
            raise CacheError(f"cache entry {str(path)!r}: stored for other inputs than its name "
                             "says; delete it to recompute")
        self.hits += 1
        return entry["value"]

    def put(self, kind: str, inputs: dict, value) -> Path:
        """Store ``value`` (JSON-serialisable, finite) for ``inputs``; returns the file."""
        path = self._path(kind, self.key(inputs))
        body = json.dumps({"schema": SCHEMA, "kind": kind, "inputs": inputs, "value": value},
                          sort_keys=True, indent=1, allow_nan=False)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp_", suffix=".json")
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(body)
            os.replace(tmp, path)
        except OSError as exc:
            raise CacheError(f"cache folder {str(self.folder)!r}: cannot write an entry "
                             f"({exc.strerror or exc})") from None
        return path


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
    with ``--no-cache``."""
    if args.no_cache:
        return None
    from wmr_symbolic.core.artifacts import probe_writable
    cache = ResultCache(args.cache)  # a file there: CacheError naming the cache folder
    probe_writable(args.cache)
    return cache
