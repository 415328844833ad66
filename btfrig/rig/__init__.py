"""btfrig.rig: the real rig: device interface, drivers, kinematics and the station.

:mod:`.device` (the small device interface, statuses, limits), drivers :mod:`.dynamixel`,
:mod:`.grbl`, :mod:`.lamp`, :mod:`.camera` and :mod:`.gphoto` (with :mod:`.serialline`),
:mod:`.kinematics` and :mod:`.topologies` (poses of a rig), :mod:`.motion` (motion profiles),
:mod:`.station` (every device of a config behind one object), :mod:`.schema` (the ``rig`` and
``camera`` config sections), :mod:`.cli` (``btfrig check``).

May import: the bottom modules only. Drivers never know whether the port they open is a device
or the simulator's pseudo-terminal.
"""
