"""softtrack and SOFA (SoftRobots) scenes, both ways.

:mod:`.dump_scene` runs inside SOFA's Python (SofaPython3) after ``Sofa.Simulation.init``
and writes the robot as a softtrack config and mesh file, in the scene's units.
:mod:`.controller` is the designed controller as a ``Sofa.Core.Controller`` that drives the
scene's cables (``softtrack export CONFIG --format sofa`` writes the file that builds it).
Both need only numpy and the standard library (and SOFA's ``Sofa``), so they run in whatever
Python SOFA uses.
"""
