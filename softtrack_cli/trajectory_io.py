"""Trajectory files: CSV with a header, NPZ and HDF5 arrays (the ``file`` trajectories).

Every reader returns the time column (s, shifted to start at 0) and the named columns
(converted to m), with every problem refused as an :class:`~softtrack_cli.errors.InputError`
that names the file and the place (a CSV line and column, an array, a dataset):

- **CSV**: the first non-empty line that is not a comment (``#``) is the header, comma
  separated (spaces around names are ignored): the time column (``t`` by default) and tracked
  output names (``tip.x``, ``tip.y``, ``saddle``, ...). Every further line has one number per
  column.
- **NPZ**: one array per column, each 1-D of the same length, named as the CSV header would be
  (``t``, ``tip.x``, ...).
- **HDF5**: the same as datasets, at the top of the file or in ``group``.

The names are checked against the tracked outputs by the caller (they are not known here);
units are those stated in the config (:data:`TIME_UNITS`, :data:`LENGTH_UNITS`).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .errors import InputError

#: Seconds per time unit.
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
#: Metres per length unit.
LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6}
#: File extensions of each format (``format: auto``).
EXTENSIONS = {".csv": "csv", ".txt": "csv", ".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5"}


def detect_format(path: Path, fmt: str = "auto") -> str:
    """``csv``, ``npz`` or ``hdf5`` from ``fmt`` or the extension."""
    if fmt != "auto":
        return fmt
    ext = Path(path).suffix.lower()
    if ext not in EXTENSIONS:
        raise InputError(f"{path}: cannot tell the trajectory format from the extension "
                         f"{ext!r}; use {sorted(EXTENSIONS)} or set format")
    return EXTENSIONS[ext]


def _finish(path, t, columns: dict[str, np.ndarray], time_unit: str, length_unit: str,
            where: dict[str, str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    if time_unit not in TIME_UNITS:
        raise InputError(f"{path}: unknown time unit {time_unit!r}; use {sorted(TIME_UNITS)}")
    if length_unit not in LENGTH_UNITS:
        raise InputError(f"{path}: unknown length unit {length_unit!r}; use {sorted(LENGTH_UNITS)}")
    t = np.asarray(t, float) * TIME_UNITS[time_unit]
    if t.size < 2:
        raise InputError(f"{path}: a trajectory needs at least two samples, got {t.size}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(f"{path}: time is not finite at {where['t'].format(i=int(bad[0]))}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise InputError(f"{path}: time must increase strictly; {where['t'].format(i=i)} has "
                         f"t = {t[i]:g} s after {t[i - 1]:g} s")
    out = {}
    for name, col in columns.items():
        col = np.asarray(col, float)
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise InputError(f"{path}: {name} is {col[bad[0]]} at {where[name].format(i=int(bad[0]))}")
        out[name] = col * LENGTH_UNITS[length_unit]
    return t - t[0], out


def read_csv(path: Path, *, time_column: str = "t", time_unit: str = "s",
             length_unit: str = "m") -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A CSV trajectory (module docstring): ``(t (N,) s, {name: (N,) m})``."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the trajectory: {exc}") from None
    rows = []
    header = None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in next(csv.reader([line]))]
        if header is None:
            header, header_line = fields, lineno
            continue
        if len(fields) != len(header):
            raise InputError(f"{path}, line {lineno}: {len(fields)} values for the {len(header)} "
                             f"columns of the header (line {header_line})")
        vals = []
        for col, f in zip(header, fields):
            try:
                vals.append(float(f))
            except ValueError:
                raise InputError(f"{path}, line {lineno}, column {col!r}: {f!r} is not a number") from None
        rows.append((lineno, vals))
    if header is None:
        raise InputError(f"{path}: no header line (e.g. 't, tip.x, tip.y')")
    if time_column not in header:
        raise InputError(f"{path}, line {header_line}: no time column {time_column!r} in the "
                         f"header {header}")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"{path}, line {header_line}: column {dup[0]!r} appears twice")
    data = np.array([v for _, v in rows], float).reshape(len(rows), len(header))
    lines = [ln for ln, _ in rows]
    where = {name: _line_locator(lines, name) for name in header}
    where["t"] = _line_locator(lines, time_column)
    it = header.index(time_column)
    cols = {name: data[:, j] for j, name in enumerate(header) if j != it}
    return _finish(path, data[:, it], cols, time_unit, length_unit, where)


class _line_locator(str):
    """``where`` text of a CSV sample: ``line L, column 'name'`` for sample ``i``."""

    def __new__(cls, lines: list[int], name: str):
        obj = super().__new__(cls, name)
        obj.lines, obj.name = lines, name
        return obj

    def format(self, i: int) -> str:  # noqa: A003 - mirrors str.format for _finish
        return f"line {self.lines[i]}, column {self.name!r}"


class _array_locator(str):
    def __new__(cls, kind: str, name: str):
        obj = super().__new__(cls, name)
        obj.kind, obj.name = kind, name
        return obj

    def format(self, i: int) -> str:  # noqa: A003
        return f"{self.kind} {self.name!r}, sample {i}"


def _arrays(path, arrays: dict[str, np.ndarray], kind: str, time_column: str, time_unit: str,
            length_unit: str):
    if time_column not in arrays:
        raise InputError(f"{path}: no {kind} {time_column!r} (the time); found {sorted(arrays)}")
    n = None
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.ndim != 1:
            raise InputError(f"{path}: {kind} {name!r} must be 1-D, got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.number):
            raise InputError(f"{path}: {kind} {name!r} is not numeric ({a.dtype})")
        if n is None:
            n = a.size
        elif a.size != n:
            raise InputError(f"{path}: {kind} {name!r} has {a.size} samples, "
                             f"{time_column!r} has {arrays[time_column].size}")
    where = {name: _array_locator(kind, name) for name in arrays}
    where["t"] = _array_locator(kind, time_column)
    cols = {k: v for k, v in arrays.items() if k != time_column}
    return _finish(path, arrays[time_column], cols, time_unit, length_unit, where)


def read_npz(path: Path, *, time_column: str = "t", time_unit: str = "s",
             length_unit: str = "m") -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """An NPZ trajectory: one 1-D array per column (module docstring)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the NPZ trajectory: {exc}") from None
    return _arrays(path, arrays, "array", time_column, time_unit, length_unit)


def read_hdf5(path: Path, *, time_column: str = "t", time_unit: str = "s",
              length_unit: str = "m", group: str | None = None
              ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """An HDF5 trajectory: one 1-D dataset per column, at the top or in ``group``."""
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            node = f if group is None else f.get(group)
            if node is None or not isinstance(node, h5py.Group):
                raise InputError(f"{path}: no group {group!r}")
            arrays = {k: np.asarray(v[()]) for k, v in node.items() if isinstance(v, h5py.Dataset)}
    except OSError as exc:
        raise InputError(f"{path}: cannot read the HDF5 trajectory: {exc}") from None
    return _arrays(path, arrays, "dataset", time_column, time_unit, length_unit)


def read_trajectory(path: Path, *, fmt: str = "auto", time_column: str = "t",
                    time_unit: str = "s", length_unit: str = "m", group: str | None = None
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read a trajectory file of any supported format (module docstring).

    Returns
    -------
    t : (N,) float, s
        From 0, strictly increasing.
    columns : dict name → (N,) float, m
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: trajectory file not found")
    kind = detect_format(path, fmt)
    opts = dict(time_column=time_column, time_unit=time_unit, length_unit=length_unit)
    if kind == "csv":
        return read_csv(path, **opts)
    if kind == "npz":
        return read_npz(path, **opts)
    if kind == "hdf5":
        return read_hdf5(path, group=group, **opts)
    raise InputError(f"{path}: unknown trajectory format {kind!r}")
