"""The designed controller for a robot: the controller bundle and its exports.

:mod:`.bundle` builds the :class:`~softtrack_cli.runtime.ControllerBundle` of a design (the
numerics: the exact inverse of the reference model, the operating-point offsets, which tracked
outputs are combinations of the measured ones). One writer module per format turns a bundle
into files and computes nothing: :mod:`.c_code` (C99 header and source), :mod:`.matlab`
(``.mat`` files under the names of the authors' toolbox, and a ``.m`` step function),
:mod:`.sofa` (a SofaPython3 controller for a SoftRobots scene), :mod:`.ros2` (a ROS 2
parameters file). Stage ``export`` (:mod:`softtrack_cli.stages.export_stage`) runs them.

:mod:`.mesh_files` writes the robot's body for ParaView (``.vtu``), for stage ``mesh``.
"""

#: Export formats (``softtrack export CONFIG --format ...``, ``export.formats``).
FORMATS = ("c", "matlab", "sofa", "ros2")
