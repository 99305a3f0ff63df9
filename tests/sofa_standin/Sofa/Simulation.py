"""``Sofa.Simulation`` stand-in: ``init(root)`` initialises the scene graph (SOFA's
InitVisitor order: a node's objects in the order they were added, then its children)."""

from __future__ import annotations


def init(root) -> None:
    """Initialise every object of the scene, top down."""
    root._init_tree()
