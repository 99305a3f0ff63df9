"""The finite elements softtrack assembles, and the default (no heavy imports: the config
schema reads it)."""

from __future__ import annotations

#: ``P1``: 4-node linear tetrahedra (the paper's, SOFA's); ``P2``: 10-node quadratic ones
#: (method.md §2b).
ELEMENTS = ("P1", "P2")

#: The default element: P1, for now. On the trunk (ν = 0.45) P1 locks: its default mesh is
#: about 21 % high on the first bending frequency, where P2 on the same mesh is within 1 %
#: (README, "The element and the convergence report"); the default follows those numbers.
DEFAULT_ELEMENT = "P1"
