"""btfrig.sim: the simulated rig, speaking the real devices' protocols, and the Mitsuba camera.

Devices on pseudo-terminals (:mod:`.servo` with :mod:`.servo_packet`, :mod:`.stage`, :mod:`.lamp`,
:mod:`.pty`), all on a virtual clock (:mod:`.clock`) with seeded faults (:mod:`.faults`), put
together by :mod:`.rig` (``SimRig``); the camera (:mod:`.camera`, :mod:`.cameramodel`,
:mod:`.sensor`, :mod:`.dng`) renders through :mod:`.scene` (Mitsuba; :mod:`.materials`,
:mod:`.geometry`, :mod:`.spectral`, :mod:`.variants`) or the analytic :mod:`.planar` renderer
(``sim.renderer: planar``); :mod:`.groundtruth` renders the true normtexture stack;
:mod:`.preflight`, :mod:`.schema`, :mod:`.profile`; :mod:`.cli` (``sim-render``, ``groundtruth``).

May import: the bottom modules and ``rig`` (its protocols, kinematics and motion profiles).
Never ``acquisition``, ``postprocess``, ``compress`` or ``pipeline``.
"""
