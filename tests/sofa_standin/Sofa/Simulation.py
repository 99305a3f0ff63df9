"""``Sofa.Simulation`` stand-in: ``init(root)`` initialises the scene graph (SOFA's
InitVisitor order: a node's objects in the order they were added, then its children);
``animate(root, dt)`` sends the animation events to the Python controllers, top down, with
SOFA's event dictionaries. The stand-in has no physics: a test moves the scene's points
between two calls (from a plant of its own)."""

from __future__ import annotations


def init(root) -> None:
    """Initialise every object of the scene, top down."""
    root._init_tree()


def animate(root, dt: float) -> None:
    """One time step: ``onAnimateBeginEvent``, then ``onAnimateEndEvent`` (no physics)."""
    root._dispatch("onAnimateBeginEvent", {"type": "AnimateBeginEvent", "isHandled": False, "dt": float(dt)})
    root._dispatch("onAnimateEndEvent", {"type": "AnimateEndEvent", "isHandled": False, "dt": float(dt)})
