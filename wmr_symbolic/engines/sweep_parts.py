"""The parts folder of a sweep: what :func:`~wmr_symbolic.engines.sweep.run_sweep` keeps between
runs so that it can resume.

``<out>/parts/`` holds one JSON file per finished batch (:func:`write_part`, written
atomically; :func:`read_parts` reads them back, skipping a damaged one, whose runs are redone)
and ``state.json`` (:func:`write_state`): the run function's name (:func:`run_fn_name_of`;
another one is refused by :func:`check_state`) and the hash of its code (:func:`code_hash`;
parts of other code are computed again, not mixed with new rows in one table).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

from wmr_symbolic.core.artifacts import check_writable, json_text, writing
from wmr_symbolic.core.errors import ConfigError

__all__ = ["write_part", "read_parts", "check_state", "finished_runs", "code_hash",
           "write_state", "run_fn_name_of"]


def write_part(parts_dir: Path, rows: list[dict]) -> Path:
    """Atomically write one part file (temp file + os.replace); the name hashes its run ids."""
    digest = hashlib.sha256(";".join(r["run_id"] for r in rows).encode()).hexdigest()[:16]
    dest = parts_dir / f"part-{digest}.json"
    with writing(dest):  # a full disk is an OutputError naming the file, not a traceback
        fd, tmp = tempfile.mkstemp(prefix=".part-", suffix=".tmp", dir=parts_dir)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(json.dumps({"rows": rows}, sort_keys=True, allow_nan=False))
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, dest)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
    return dest


def read_parts(parts_dir: Path) -> dict[str, dict]:
    """Rows of all part files by run id (first part in name order wins; unreadable parts skipped)."""
    rows: dict[str, dict] = {}
    if not parts_dir.is_dir():
        return rows
    for p in sorted(parts_dir.glob(".part-*.tmp")):   # leftovers of a killed writer
        p.unlink(missing_ok=True)
    for p in sorted(parts_dir.glob("part-*.json")):
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
            part_rows = data["rows"]
        except (OSError, ValueError, KeyError, TypeError):
            continue   # its runs are simply redone
        for r in part_rows:
            if isinstance(r, dict) and isinstance(r.get("run_id"), str):
                rows.setdefault(r["run_id"], r)
    return rows


def check_state(out: Path, run_fn_name: str, code: str | None) -> bool:
    """Whether the parts in ``out`` may be resumed (reads only).

    Raises ConfigError if ``out`` holds the parts of another run function; returns False when
    they were computed by other code (``code``, the hash of the run function's source, differs
    or was not recorded), so that they are computed again instead of mixed with new ones."""
    state = out / "parts" / "state.json"
    if not state.exists():
        return True
    try:
        recorded = json.loads(state.read_text(encoding="utf-8"))
        old, old_code = recorded.get("run_fn"), recorded.get("code")
    except (OSError, ValueError, AttributeError):
        old = old_code = None
    if old is not None and old != run_fn_name:
        raise ConfigError(f"output folder {str(out)!r}: holds results of run_fn {old!r}, found "
                          f"run_fn {run_fn_name!r}; use a fresh folder or delete it")
    return code is None or old_code == code


def finished_runs(out: Path, run_fn_name: str, code: str | None) -> tuple[bool, dict]:
    """``(resumable, done)``: :func:`check_state` of ``out`` and the rows of its parts by run
    id (:func:`read_parts`; none when the parts may not be resumed): the runs a sweep into
    ``out`` with this run function skips."""
    resumable = check_state(out, run_fn_name, code)
    return resumable, (read_parts(out / "parts") if resumable else {})


def code_hash(fn) -> str | None:
    """SHA-256 of the source of the run function's module and of what it imports of its
    package (:func:`~wmr_symbolic.core.cache.source_hash`); None for a function without a
    source file."""
    import sys

    from wmr_symbolic.core.cache import source_hash
    mod = sys.modules.get(getattr(getattr(fn, "func", fn), "__module__", None) or "")
    if mod is None or getattr(mod, "__file__", None) is None:
        return None
    return source_hash(mod)


def write_state(out: Path, run_fn_name: str, code: str | None = None) -> Path:
    """Create ``out/parts`` and record the run function and its code there (once)."""
    parts_dir = check_writable(out) / "parts"
    parts_dir.mkdir(exist_ok=True)
    state = parts_dir / "state.json"
    if not state.exists():
        with writing(state):
            state.write_text(json_text({"run_fn": run_fn_name, "code": code}), encoding="utf-8")
    return parts_dir


def run_fn_name_of(fn) -> str:
    """The run function's name in ``state.json`` and ``runs.json``: module and qualified name
    (a ``functools.partial`` is named by its function), followed by ``[<sweep_identity>]`` when
    the function carries a string attribute ``sweep_identity`` (what its bound arguments
    change in the results, e.g. a hash of bound configurations), so that a folder made with
    other bound arguments is not resumed into."""
    ident = getattr(fn, "sweep_identity", None)
    fn = getattr(fn, "func", fn)
    name = f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"
    return name if not isinstance(ident, str) else f"{name}[{ident}]"
