"""The result of ``wmr compare``: :class:`CompareResult`, with save/load (JSON + NPZ, no pickle).

:func:`wmr_symbolic.studies.compare_run.run_compare` returns it and
:func:`wmr_symbolic.studies.compare_report.write_compare` writes it; :meth:`CompareResult.save`
and :meth:`CompareResult.load` keep it between the two (as
:class:`wmr_symbolic.robot.results.SimulationResult` does for one closed loop).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wmr_symbolic.core.artifacts import read_result_files, result_files
from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError

__all__ = ["CompareResult"]


def _json_copy(obj, where: str):
    """Copy of a report with JSON values only (tuples become lists, numpy scalars Python ones)."""
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise WMRTypeError(f"{where}: expected str keys (JSON), found {k!r}")
            out[k] = _json_copy(v, f"{where}[{k!r}]")
        return out
    if isinstance(obj, (list, tuple)):
        return [_json_copy(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise WMRTypeError(f"{where}: expected a JSON value (dict, list, str, number, bool or None), "
                       f"found {type(obj).__name__}")


def _array_tree(obj, where: str):
    """Copy of nested dicts (str or int keys) of numeric numpy arrays."""
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if isinstance(k, bool) or not isinstance(k, (str, int)):
                raise WMRTypeError(f"{where}: expected str or int keys, found {k!r}")
            if isinstance(k, str) and "/" in k:
                raise ParameterError(f"{where}: expected keys without '/', found {k!r}")
            out[k] = _array_tree(v, f"{where}[{k!r}]")
        return out
    arr = np.array(obj)
    if arr.dtype.kind not in "biuf":
        raise WMRTypeError(f"{where}: expected a numeric array, found {type(obj).__name__} of "
                           f"dtype {arr.dtype}")
    return arr


def _layout(tree, prefix: tuple, flat: dict):
    """JSON layout of an array tree: a leaf is its NPZ key, a dict a list of [key, layout]."""
    if isinstance(tree, dict):
        return [[k, _layout(v, prefix + (k,), flat)] for k, v in tree.items()]
    key = "/".join(str(k) for k in prefix)
    if key in flat:
        raise ParameterError(f"arrays: expected distinct keys, found {key!r} twice")
    flat[key] = tree
    return key


def _from_layout(node, data, where: str):
    """Inverse of :func:`_layout` on an open NPZ file."""
    if isinstance(node, str):
        if node not in data.files:
            raise ConfigError(f"{where}: expected array {node!r} in the NPZ file, found none")
        return data[node]
    if isinstance(node, list) and all(isinstance(e, list) and len(e) == 2 for e in node):
        return {k: _from_layout(v, data, where) for k, v in node}
    raise ConfigError(f"{where}: expected an array key or a list of [key, layout] pairs, found "
                      f"{type(node).__name__}")


@dataclass(frozen=True, kw_only=True, eq=False)
class CompareResult:
    """What :func:`~wmr_symbolic.studies.compare_run.run_compare` computed: report and plot arrays.

    Both are copied at construction (the report to JSON values: tuples become lists; the order
    of the keys is kept, it is the order of the Markdown sections).

    Attributes
    ----------
    report : dict
        ``{"settings": CompareSettings.to_json(), "scenarios": {name: report},
        "keys": COMPARE_KEYS}``; each scenario report is described by
        :data:`wmr_symbolic.studies.compare_scenario.COMPARE_KEYS`.
        Wall-clock timings are its ``*time*_s`` keys
        (:func:`wmr_symbolic.studies.compare_report.split_timing`).
    arrays : dict
        ``{name: {"slices": {i: {"a", "J_star", "ADP <preset>"..., "LQR"}}, "hjb": {<preset>..., "lqr"}}}``
        of numpy arrays: value-function slices along ``x[i]`` (int ``i``), each of shape
        (slice_points,) with ``a`` the coordinate [m] and the three value functions (cost
        units; ``J_star`` is NaN where a solve failed), ``{}`` on a disturbed plant or with
        ``slice_points = 0``; and the relative HJB residuals, shape (hjb_samples,), for the
        learned and the LQR weights.
    cache_counts : tuple of int
        ``(reused, computed)``: ``J*`` solutions taken from the
        :class:`~wmr_symbolic.core.cache.ResultCache` of the run and solutions computed and
        stored there; ``(0, 0)`` without a cache (not saved: it describes the run, not the
        result).
    """

    report: dict
    arrays: dict
    cache_counts: tuple = (0, 0)

    def __post_init__(self):
        if not isinstance(self.report, dict):
            raise WMRTypeError(f"report: expected a dict, found {type(self.report).__name__}")
        if not isinstance(self.arrays, dict):
            raise WMRTypeError(f"arrays: expected a dict, found {type(self.arrays).__name__}")
        object.__setattr__(self, "report", _json_copy(self.report, "report"))
        object.__setattr__(self, "arrays", _array_tree(self.arrays, "arrays"))

    def save(self, path) -> tuple[Path, Path]:
        """Write ``<path>.npz`` (the arrays) and ``<path>.json`` (the report, the array layout).

        Parameters
        ----------
        path : str or os.PathLike
            Path without suffix (a suffix is replaced).

        Returns
        -------
        (pathlib.Path, pathlib.Path)
            The NPZ and the JSON file.

        Raises
        ------
        ParameterError
            If the report holds NaN or inf (not JSON).
        """
        npz, js = result_files(path)
        flat: dict = {}
        layout = _layout(self.arrays, (), flat)
        try:
            text = json.dumps({"report": self.report, "arrays": layout}, indent=2,
                              allow_nan=False)
        except ValueError as exc:
            raise ParameterError(f"report: expected finite numbers (JSON), found {exc}") from exc
        np.savez(npz, **flat)
        js.write_text(text + "\n")
        return npz, js

    @classmethod
    def load(cls, path) -> "CompareResult":
        """Load a result written by :meth:`save` (``path`` with or without suffix)."""
        meta, npz, js = read_result_files(path)
        if set(meta) != {"report", "arrays"}:
            raise ConfigError(f"{str(js)!r}: expected the keys ['arrays', 'report'], found "
                              f"{sorted(meta)}")
        with np.load(npz) as data:
            arrays = _from_layout(meta["arrays"], data, str(js))
        return cls(report=meta["report"], arrays=arrays)
