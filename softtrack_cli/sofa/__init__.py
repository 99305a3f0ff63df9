"""Bringing a SOFA (SoftRobots) scene's robot into softtrack.

:mod:`.dump_scene` runs inside SOFA's Python (SofaPython3) after ``Sofa.Simulation.init``
and writes the robot as a softtrack config and mesh file, in the scene's units. It needs
only numpy and the standard library, so it runs in whatever Python SOFA uses.
"""
