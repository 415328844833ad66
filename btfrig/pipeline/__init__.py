"""btfrig.pipeline: the end-to-end jobs: the demo, Dask batches, the report.

:mod:`.demo` runs a simulated measurement end to end; :mod:`.batch` postprocesses and compresses
many runs on a Dask cluster (:mod:`.shotwork`: its worker units and the named stand-in shot
processor ``--processor standin``; :mod:`.batchsummary`, :mod:`.compressout`); :mod:`.report`,
:mod:`.reportdata`, :mod:`.plots`, :mod:`.rigtime`, :mod:`.fidelity` and :mod:`.trade` make the
HTML report and its tables; :mod:`.cli` holds ``demo``, ``batch`` and ``report``.

May import: the bottom modules, ``rig``, ``sim``, ``acquisition``, ``postprocess`` and
``compress``. Never the command modules, and never ``btfrig.testing``.
"""
