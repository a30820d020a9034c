"""The one comparison of regenerated artifacts with the committed ones (the staleness tests).

A staleness test regenerates a report into a temporary folder and calls :func:`stale_files`.
Nothing process-wide is needed for it to pass on another machine: numbers are compared to a
tolerance, figures by their presence and pixel size (docs/design.md, "Reproducible artifacts").

Rules, per kind of file:

- ``.json``: the same structure and strings; numbers within the tolerance (booleans and
  integers exactly);
- ``.csv``: the same header and cells; a numeric cell within the tolerance;
- any other text (Markdown, C): the same text between the numbers, the numbers within the
  tolerance, where a number printed with a decimal point or an exponent may also differ by one
  unit of its last printed digit (a last-bit difference of the value can flip the rounding of a
  ``.3g`` or ``.1f`` figure);
- ``.png``: the same pixel size; the bytes are not compared (a figure draws numbers the tables
  and JSON files hold, which are compared);
- SHA-256 digests (64 hex digits: the inputs hash of a header) are masked: a report's hash may
  cover the rows it was made from, and so changes with their last bits, while its inputs are
  compared through the text itself.

Tolerance: :data:`REL` (relative) and :data:`ABS` (absolute) unless a test states its own
with its reason.  The same code on another CPU differs in the last bits of a result
(OpenBLAS and NumPy choose kernels by CPU, ~1e-15 relative); a closed loop carries that over
thousands of steps; the committed JSON files round to 10 significant digits.  1e-9 relative is
one unit of the tenth digit.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import struct
from pathlib import Path

#: default relative and absolute tolerance (see the module docstring for the reason)
REL = 1e-9
ABS = 1e-12

_DIGEST = re.compile(r"\b[0-9a-f]{64}\b")
_NUMBER = re.compile(r"(?<![A-Za-z0-9_.])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def _close(a: float, b: float, rel: float, abs_: float, unit: float = 0.0) -> bool:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return True
    return abs(a - b) <= max(rel * max(abs(a), abs(b)), abs_, unit * (1 + 1e-9))


def _unit(token: str) -> float:
    """One unit of the last printed digit of a number printed with a point or an exponent."""
    mant, _, exp = token.lower().partition("e")
    if "." not in mant and not exp:
        return 0.0            # an integer (a count, an index) is compared exactly
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 10.0 ** (int(exp or 0) - decimals)


def _compare_json(a, b, rel, abs_, where="") -> str | None:
    if isinstance(a, bool) or isinstance(b, bool) or not (
            isinstance(a, (int, float)) and isinstance(b, (int, float))):
        if type(a) is not type(b):
            return f"{where}: {a!r} != {b!r}"
        if isinstance(a, dict):
            if list(a) != list(b):
                return f"{where}: keys {list(a)} != {list(b)}"
            for k in a:
                bad = _compare_json(a[k], b[k], rel, abs_, f"{where}.{k}")
                if bad:
                    return bad
            return None
        if isinstance(a, list):
            if len(a) != len(b):
                return f"{where}: length {len(a)} != {len(b)}"
            for i, (x, y) in enumerate(zip(a, b)):
                bad = _compare_json(x, y, rel, abs_, f"{where}[{i}]")
                if bad:
                    return bad
            return None
        if isinstance(a, str):
            return None if _DIGEST.sub("<sha256>", a) == _DIGEST.sub("<sha256>", b) else \
                f"{where}: {a!r} != {b!r}"
        return None if a == b else f"{where}: {a!r} != {b!r}"
    if isinstance(a, int) and isinstance(b, int):
        return None if a == b else f"{where}: {a} != {b}"
    return None if _close(float(a), float(b), rel, abs_) else f"{where}: {a!r} != {b!r}"


def _compare_csv(a: str, b: str, rel, abs_) -> str | None:
    ra, rb = list(csv.reader(io.StringIO(a))), list(csv.reader(io.StringIO(b)))
    if len(ra) != len(rb) or (ra and ra[0] != rb[0]):
        return f"{len(ra)} rows, header {ra[:1]} != {len(rb)} rows, header {rb[:1]}"
    for i, (x, y) in enumerate(zip(ra, rb)):
        if len(x) != len(y):
            return f"row {i}: {len(x)} cells != {len(y)}"
        for j, (u, v) in enumerate(zip(x, y)):
            if u == v:
                continue
            try:
                fu, fv = float(u), float(v)
            except ValueError:
                return f"row {i}, column {ra[0][j]!r}: {u!r} != {v!r}"
            if not _close(fu, fv, rel, abs_):
                return f"row {i}, column {ra[0][j]!r}: {u} != {v}"
    return None


def _compare_text(a: str, b: str, rel, abs_) -> str | None:
    a, b = _DIGEST.sub("<sha256>", a), _DIGEST.sub("<sha256>", b)
    if a == b:
        return None
    na, nb = _NUMBER.findall(a), _NUMBER.findall(b)
    ta, tb = _NUMBER.split(a), _NUMBER.split(b)
    if ta != tb or len(na) != len(nb):
        for k, (x, y) in enumerate(zip(a.splitlines(), b.splitlines())):
            if _NUMBER.split(x) != _NUMBER.split(y):
                i = next((i for i, (p, q) in enumerate(zip(x, y)) if p != q), min(len(x), len(y)))
                lo = max(0, i - 40)  # where the lines part, not only where they start
                return (f"line {k + 1}, column {i + 1}: {x[lo:i + 80]!r} != "
                        f"{y[lo:i + 80]!r}")
        return "the text differs (lines added or removed)"
    for x, y in zip(na, nb):
        if not _close(float(x), float(y), rel, abs_, max(_unit(x), _unit(y))):
            return f"number {x} != {y}"
    return None


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        return (-1, -1)
    return struct.unpack(">II", head[16:24])


def compare_file(produced, committed, *, rel: float = REL, abs_: float = ABS) -> str | None:
    """None if ``produced`` matches ``committed`` by the rules above, else what differs."""
    produced, committed = Path(produced), Path(committed)
    if not committed.is_file():
        return "not committed"
    if produced.suffix == ".png":
        sa, sb = _png_size(produced), _png_size(committed)
        return None if sa == sb and sa != (-1, -1) else f"figure size {sa} != {sb}"
    if produced.read_bytes() == committed.read_bytes():
        return None
    a, b = produced.read_text(encoding="utf-8"), committed.read_text(encoding="utf-8")
    if produced.suffix == ".json":
        return _compare_json(json.loads(a), json.loads(b), rel, abs_, produced.name)
    if produced.suffix == ".csv":
        return _compare_csv(a, b, rel, abs_)
    return _compare_text(a, b, rel, abs_)


def _committed(root: Path, folders: set, skip: set) -> list[Path]:
    """The files git tracks directly in ``root`` and in its sub-folders named in ``folders``
    (the ones the regeneration writes into: ``reports/`` holds the folders of several
    commands)."""
    import subprocess
    out = subprocess.run(["git", "ls-files", "-z", "--", "."], cwd=root, capture_output=True,
                         check=True).stdout.decode()
    paths = [Path(p) for p in out.split("\0") if p]
    return sorted(p for p in paths if (len(p.parts) == 1 or p.parts[0] in folders)
                  and p.name not in skip and not skip & set(p.parts))


def stale_files(produced_root, committed_root, *, skip=(), rel: float = REL,
                abs_: float = ABS) -> list[str]:
    """The files below ``produced_root`` that do not match those below ``committed_root``.

    Parameters
    ----------
    produced_root, committed_root : path-like
        The regenerated folder and the committed one.
    skip : iterable of str
        File names and folder names not compared (run-dependent files, resume state).
    rel, abs_ : float
        Tolerance of the numbers (default :data:`REL`, :data:`ABS`).

    Returns
    -------
    list of str
        ``"<relative path>: <what differs>"`` per stale file.
    """
    produced_root, committed_root = Path(produced_root), Path(committed_root)
    skip = set(skip)
    produced = sorted(p.relative_to(produced_root) for p in produced_root.rglob("*")
                      if p.is_file() and p.name not in skip and not skip & set(p.parts))
    assert produced, f"nothing was generated in {produced_root}"
    out = [f"{rel_path}: committed, but no longer written"
           for rel_path in _committed(committed_root,
                                      {p.parts[0] for p in produced if len(p.parts) > 1}, skip)
           if rel_path not in set(produced)]
    for rel_path in produced:
        bad = compare_file(produced_root / rel_path, committed_root / rel_path, rel=rel,
                           abs_=abs_)
        if bad:
            out.append(f"{rel_path}: {bad}")
    return out
