"""Output matrices ``C_m`` (measured) and ``C_t`` (tracked) from named rows (method.md §2).

Base rows, each a linear function of the free-DOF displacement ``q``:

- ``<marker>.x``, ``<marker>.y``, ``<marker>.z``: the displacement (m) of a marker point,
  interpolated barycentrically in its tetrahedron (the one containing it, or for a point
  outside the nearest one, extrapolated as SOFA's ``BarycentricMapping`` does);
- ``<cable>``: the cable's shortening (m), a row of ``H`` (what a motor encoder measures).

Derived rows are linear combinations of rows already defined, written as a string
``"saddle = cable1 - cable2 + cable3 - cable4"`` (coefficients as ``0.5*tip.x`` or
``2 cable1``) or as an :class:`OutputCombination`. A spec list may name a marker alone
(``"tip"``), which stands for its three rows.

Errors carry the offending name so that the CLI can point at the config entry:
:class:`UnknownOutputError` (an ``InputError`` and a ``KeyError``) for a name that is not a
row, :class:`OutputSpecError` (an ``InputError`` and a ``ValueError``) for a malformed or
duplicate spec. Both have ``.name`` and ``.index`` (position in the spec list, or None).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..mesh.locate import attach_points
from ..mesh.types import BodyMesh
from .cables import point_weights

#: Axis suffixes of marker rows.
AXES = ("x", "y", "z")

_NAME = r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)?"
_NUMBER = r"(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_TERM = re.compile(
    rf"\s*(?P<sign>[+-])?\s*(?:(?P<coef>{_NUMBER})\s*\*?\s*)?(?P<name>{_NAME})\s*"
)
_DEFINITION = re.compile(rf"^\s*(?P<name>{_NAME})\s*=(?P<expr>.*)$")


class UnknownOutputError(InputError, KeyError):
    """An output spec names a row that does not exist.

    Attributes
    ----------
    name : str
        The unknown name.
    index : int or None
        Position of the spec in its list.
    available : tuple of str
        The names that do exist.
    context : str
        Which list (``"measured"``, ``"tracked"``), or ``""``.
    """

    def __init__(self, name: str, available: Iterable[str], index: int | None = None, context: str = ""):
        self.name = name
        self.index = index
        self.context = context
        self.available = tuple(available)
        where = f" (in {context})" if context else ""
        shown = ", ".join(self.available[:12]) + (", ..." if len(self.available) > 12 else "")
        super().__init__(f"unknown output row '{name}'{where}; available: {shown}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class OutputSpecError(InputError, ValueError):
    """An output spec is malformed or defines a name twice.

    Attributes
    ----------
    name : str
        The spec text or the duplicated name.
    index : int or None
        Position of the spec in its list.
    context : str
        Which list (``"measured"``, ``"tracked"``), or ``""``.
    """

    def __init__(self, message: str, name: str, index: int | None = None, context: str = ""):
        self.name = name
        self.index = index
        self.context = context
        super().__init__(message)


@dataclass(frozen=True)
class OutputCombination:
    """A derived output row ``Σ coef · row``.

    Attributes
    ----------
    name : str
    terms : tuple of (str, float)
        Row names and coefficients.
    """

    name: str
    terms: tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class OutputRows:
    """Named output rows over the free DOFs.

    Attributes
    ----------
    matrix : (p, n) csr_matrix
        One row per name (m of output per m of DOF displacement).
    names : tuple of str
    markers : tuple of str
        Marker names (each has rows ``<name>.x/.y/.z``).
    """

    matrix: sp.csr_matrix
    names: tuple[str, ...]
    markers: tuple[str, ...] = ()

    def index(self) -> dict[str, int]:
        """Row index of every name."""
        return {n: i for i, n in enumerate(self.names)}


def parse_combination(text: str, index: int | None = None) -> OutputCombination:
    """Parse ``"name = [c1 *] row1 (+|-) [c2 *] row2 ..."``.

    Parameters
    ----------
    text : str
        E.g. ``"saddle = cable1 - cable2 + cable3 - cable4"``, ``"d = 0.5*tip.x - 2 tip.y"``.
    index : int, optional
        Position in the spec list, carried by the error.

    Returns
    -------
    OutputCombination

    Raises
    ------
    OutputSpecError
        If the text is not of that form or names a row twice.
    """
    m = _DEFINITION.match(text)
    if m is None:
        raise OutputSpecError(
            f"output combination '{text}' must read 'name = [coef*]row +/- [coef*]row ...'", text, index
        )
    expr = m.group("expr")
    terms: list[tuple[str, float]] = []
    pos = 0
    while pos < len(expr):
        t = _TERM.match(expr, pos)
        if t is None or t.end() == pos or (terms and t.group("sign") is None):
            raise OutputSpecError(
                f"output combination '{text}': cannot parse '{expr[pos:].strip()}'", text, index
            )
        coef = float(t.group("coef")) if t.group("coef") else 1.0
        if t.group("sign") == "-":
            coef = -coef
        terms.append((t.group("name"), coef))
        pos = t.end()
    if not terms:
        raise OutputSpecError(f"output combination '{text}' has no terms", text, index)
    names = [n for n, _ in terms]
    if len(set(names)) != len(names):
        raise OutputSpecError(f"output combination '{text}' names a row twice", text, index)
    return OutputCombination(m.group("name"), tuple(terms))


def marker_rows(mesh: BodyMesh, free_dofs: np.ndarray, interpolation=None) -> OutputRows:
    """Displacement rows of every marker, by barycentric interpolation (P1) or through the
    P2 shape functions (``interpolation``: :class:`softtrack_cli.fem.p2.QuadraticTets`).

    Parameters
    ----------
    mesh : BodyMesh
    free_dofs : (n,) int
    interpolation : PointInterpolation, optional
        See :mod:`.cables`; ``free_dofs`` then index its nodes.

    Returns
    -------
    OutputRows
        Rows ``<marker>.x/.y/.z`` (3 per marker), in marker order.

    Raises
    ------
    InputError
        For duplicate marker names or a marker farther outside the body than
        ``mesh.attach_tolerance``.
    """
    names = [mk.name for mk in mesh.markers]
    if len(set(names)) != len(names):
        raise InputError(f"mesh: duplicate marker names {sorted({n for n in names if names.count(n) > 1})}")
    n_nodes = len(mesh.nodes) if interpolation is None else interpolation.n_nodes
    if not mesh.markers:
        return OutputRows(sp.csr_matrix((0, len(free_dofs))), (), ())
    points = np.vstack([np.asarray(mk.point, dtype=float).reshape(1, 3) for mk in mesh.markers])
    rows_out, cols_out, vals_out = [], [], []
    for k, mk in enumerate(mesh.markers):
        att = attach_points(
            mesh.nodes, mesh.tets, points[k : k + 1], tolerance=mesh.attach_tolerance, label=f"marker '{mk.name}'"
        )
        node, w = point_weights(mesh.tets, att.tet_index, att.barycentric, interpolation)
        for axis in range(3):
            rows_out.append(np.full(node.shape[1], 3 * k + axis))
            cols_out.append(3 * node[0] + axis)
            vals_out.append(w[0])
    full = sp.coo_matrix(
        (np.concatenate(vals_out), (np.concatenate(rows_out), np.concatenate(cols_out))),
        shape=(3 * len(mesh.markers), 3 * n_nodes),
    ).tocsr()
    C = full[:, np.asarray(free_dofs)].tocsr()
    row_names = tuple(f"{n}.{a}" for n in names for a in AXES)
    return OutputRows(C, row_names, tuple(names))


def base_output_rows(
    mesh: BodyMesh, H: sp.spmatrix, cable_names: Sequence[str], free_dofs: np.ndarray, interpolation=None
) -> OutputRows:
    """All base rows: marker displacements, then cable shortenings.

    Parameters
    ----------
    mesh : BodyMesh
    H : (m, n) sparse
        Cable matrix on the free DOFs.
    cable_names : sequence of str
    free_dofs : (n,) int
    interpolation : PointInterpolation, optional
        P2 attachment of the markers (see :func:`marker_rows`).

    Returns
    -------
    OutputRows

    Raises
    ------
    InputError
        If a cable and a marker row share a name.
    """
    markers = marker_rows(mesh, free_dofs, interpolation)
    clash = set(markers.names) & set(cable_names)
    if clash:
        raise InputError(f"mesh: names used by both a cable and a marker row: {sorted(clash)}")
    C = sp.vstack([markers.matrix, sp.csr_matrix(H)]).tocsr()
    return OutputRows(C, markers.names + tuple(cable_names), markers.markers)


def build_output_matrix(
    specs: Sequence[str | OutputCombination],
    rows: OutputRows,
    *,
    context: str = "outputs",
) -> tuple[sp.csr_matrix, tuple[str, ...]]:
    """Build an output matrix (``C_m`` or ``C_t``) from a list of specs.

    Parameters
    ----------
    specs : sequence of str or OutputCombination
        Each is a row name (``"tip.x"``, ``"cable1"``), a marker name (``"tip"``, its three
        rows), a combination string ``"name = ..."`` or an :class:`OutputCombination`. A
        combination may use the base rows and the combinations defined before it in the
        list.
    rows : OutputRows
        The base rows (:func:`base_output_rows`).
    context : str
        Named in error messages (``"measured"``, ``"tracked"``).

    Returns
    -------
    C : (p, n) csr_matrix
    names : tuple of str
        One per row.

    Raises
    ------
    UnknownOutputError
        A spec names a row or marker that does not exist.
    OutputSpecError
        A malformed combination, a combination that redefines an existing name, a row
        listed twice, or an empty list.
    """
    if len(specs) == 0:
        raise OutputSpecError(f"{context}: the list of outputs is empty", "", None, context)
    base_index = rows.index()
    defined: dict[str, sp.csr_matrix] = {}
    out_rows: list[sp.csr_matrix] = []
    out_names: list[str] = []

    def lookup(name: str, i: int) -> sp.csr_matrix:
        if name in defined:
            return defined[name]
        if name in base_index:
            return rows.matrix[base_index[name]]
        available = list(rows.names) + list(rows.markers) + list(defined)
        raise UnknownOutputError(name, available, i, context)

    for i, spec in enumerate(specs):
        if isinstance(spec, str) and "=" in spec:
            try:
                spec = parse_combination(spec, i)
            except OutputSpecError as exc:
                raise OutputSpecError(f"{context}: {exc}", exc.name, i, context) from None
        if isinstance(spec, OutputCombination):
            if spec.name in base_index or spec.name in defined or spec.name in rows.markers:
                raise OutputSpecError(
                    f"{context}: combination '{spec.name}' redefines an existing output name", spec.name, i, context
                )
            row = sp.csr_matrix((1, rows.matrix.shape[1]))
            for name, coef in spec.terms:
                row = row + coef * lookup(name, i)
            defined[spec.name] = sp.csr_matrix(row)
            new = [(spec.name, defined[spec.name])]
        elif isinstance(spec, str):
            if spec in rows.markers:
                new = [(f"{spec}.{a}", lookup(f"{spec}.{a}", i)) for a in AXES]
            else:
                new = [(spec, lookup(spec, i))]
        else:
            raise OutputSpecError(
                f"{context}: output spec {i} must be a string or OutputCombination, got {type(spec).__name__}",
                repr(spec),
                i,
                context,
            )
        for name, row in new:
            if name in out_names:
                raise OutputSpecError(f"{context}: output '{name}' is listed twice", name, i, context)
            out_names.append(name)
            out_rows.append(row)
    C = sp.vstack(out_rows).tocsr()
    C.eliminate_zeros()
    C.sort_indices()
    return C, tuple(out_names)


def output_names_available(rows: OutputRows) -> Mapping[str, str]:
    """Describe every name a spec may use (for CLI help and error messages).

    Parameters
    ----------
    rows : OutputRows

    Returns
    -------
    dict of str -> str
        Name -> ``"marker row"``, ``"cable"`` or ``"marker (3 rows)"``.
    """
    desc: dict[str, str] = {}
    for n in rows.names:
        desc[n] = "marker row" if n.rsplit(".", 1)[-1] in AXES and n.rsplit(".", 1)[0] in rows.markers else "cable"
    for mk in rows.markers:
        desc[mk] = "marker (3 rows)"
    return desc
