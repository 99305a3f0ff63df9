"""Symmetric quadrature rules on the tetrahedron, in barycentric coordinates (method.md §2b).

A rule is ``∫_T f dV ≈ V Σ_q w_q f(x(λ_q))`` with weights ``w_q`` that sum to 1 and points
``λ_q`` given by their four barycentric coordinates. On a straight (affine) tetrahedron it is
exact for every polynomial of degree up to :attr:`QuadratureRule.degree`; on a curved
(isoparametric) one ``V`` becomes ``|det J(λ_q)| / 6`` per point.

- :data:`DEGREE_2`: 4 points ``(a, a, a, b)`` with ``a = (5 − √5) / 20``, ``b = 1 − 3a``,
  equal weights (Stroud T3:2-1). The P2 stiffness integrand ``∇N_a · ∇N_b`` is of degree 2
  on a straight element: the stiffness is exact.
- :data:`DEGREE_5`: 14 points in three orbits, positive weights (Walkington 2000, and Keast
  1986's rule 6 family). The P2 consistent-mass integrand ``N_a N_b`` is of degree 4: the
  mass is exact.

Both are checked against the closed form ``∫_T λ^α dV = 6 V α! / (|α| + 3)!`` of every
barycentric monomial up to their degree (tests/test_p2.py).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class QuadratureRule:
    """A quadrature rule on the tetrahedron.

    Attributes
    ----------
    points : (q, 4) float
        Barycentric coordinates of the points (each row sums to 1, all in [0, 1]).
    weights : (q,) float
        Positive, summing to 1 (multiply by the element volume).
    degree : int
        Highest polynomial degree integrated exactly on a straight tetrahedron.
    """

    points: np.ndarray
    weights: np.ndarray
    degree: int


def _orbit_31(a: float) -> np.ndarray:
    """The 4 points with three barycentric coordinates equal to ``a``."""
    b = 1.0 - 3.0 * a
    return np.array([[b, a, a, a], [a, b, a, a], [a, a, b, a], [a, a, a, b]])


def _orbit_22(c: float) -> np.ndarray:
    """The 6 points with two coordinates equal to ``c`` and two to ``1/2 − c``."""
    d = 0.5 - c
    return np.array(sorted(set(itertools.permutations((c, c, d, d)))))


def _rule_degree_2() -> QuadratureRule:
    a = (5.0 - np.sqrt(5.0)) / 20.0
    return QuadratureRule(_orbit_31(a), np.full(4, 0.25), 2)


def _rule_degree_5() -> QuadratureRule:
    # Orbit parameters and weights (normalised to the unit volume) of the 14-point rule.
    a1, w1 = 0.0927352503108912, 6.0 * 0.01224884051939366
    a2, w2 = 0.3108859192633006, 6.0 * 0.01878132095300264
    c3, w3 = 0.0455037041256496, 6.0 * 0.007091003462846911
    points = np.vstack([_orbit_31(a1), _orbit_31(a2), _orbit_22(c3)])
    weights = np.concatenate([np.full(4, w1), np.full(4, w2), np.full(6, w3)])
    return QuadratureRule(points, weights / weights.sum(), 5)


#: Exact for degree 2: the P2 stiffness on straight elements.
DEGREE_2 = _rule_degree_2()
#: Exact for degree 5: the P2 consistent mass (degree 4) on straight elements.
DEGREE_5 = _rule_degree_5()
