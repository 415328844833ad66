"""btfrig.rig: the rig's geometry and its device drivers.

Holds the hardware-free geometry (``geometry`` leaf, ``topologies``, ``kinematics`` pose solver,
``motion`` trapezoid model, ``schema`` of the ``rig`` config section), the small device protocols and
Status (``device``), the drivers (``dynamixel``, ``grbl``, ``lamp``, ``camera``, ``gphoto``,
``serialline``) and the ``station`` that builds them from a config and moves their axes in groups.

May import only the bottom modules (``btfrig.frames``, ``holder``, ``config``, ``errors``, ``fileio``,
``sampling``...); never ``btfrig.sim``, ``acquisition`` or a command module (``rig/cli.py`` is a command
module and may). ``sim`` and ``acquisition`` import ``rig``, not the reverse.
"""
