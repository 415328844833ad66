"""btfrig.acquisition: plan, schedule and run a measurement on a station, journaling every frame.

:mod:`.poses` solves every (view, light) pair before anything moves; :mod:`.plan` is the plan as
data (resume is a set difference); :mod:`.schedule` orders shots and predicts the run time;
:mod:`.exposure` auto-exposes; :mod:`.preflight` refuses a bad config before a run directory
exists; :mod:`.engine` executes the plan and always cleans up; :mod:`.schema` is the config
section; :mod:`.cli` holds ``measure``, ``resume`` and ``status``.

May import: the bottom modules and ``rig`` (drivers, kinematics, the station). Never ``sim``,
``postprocess``, ``compress`` or ``pipeline``: the command module passes the camera-pose check
in (``Engine(shot_check=...)``). Only :mod:`.cli` (a command module) may wire in ``sim``.
"""
