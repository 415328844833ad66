"""btfrig.postprocess: raw shots of a run -> registered, colour-calibrated normtextures.

Reads the run directory only (``btfrig.runformat.read_run``); knows nothing of hardware.
Stages, each a plain function over arrays:

=====================  ==========================================================
:mod:`.raw`            DNG -> linear camera RGB (DN above black), saturation mask
:mod:`.hdr`            exposure bracket -> radiance (DN/s), validity
:mod:`.markers`        ArUco corners, refined as intersections of sub-pixel edges
:mod:`.registration`   pose / homography, anti-aliased resampling, actual directions
:mod:`.camcal`         Zhang calibration from the chessboard shots
:mod:`.radiometry`     dark frames, white reference (exact / separable / nearest)
:mod:`.colourcal`      chart -> colour correction picked by leave-one-out CIEDE2000
:mod:`.normtextures`   edge blending (tileability), previews
:mod:`.shots`          one shot through decode, HDR, registration, resampling
:mod:`.region`         the default shot path: only the frame window the texture reads
:mod:`.calibrate`      the run's calibration (darks, camera, white, colour)
:mod:`.pipeline`       the whole run: stack + JSON summary, progress/ETA, Dask option
:mod:`.result`         ``ShotResult`` and ``ShotProcessorProtocol`` (what ``btfrig batch`` drives)
:mod:`.posecheck`      the capture-time pose check (passed into the engine by its command)
:mod:`.spectra`        chart reflectances, lamp spectra, camera sensitivities
:mod:`.schema`         the ``postprocess`` config section
=====================  ==========================================================

Entry points: ``btfrig postprocess RUN`` (:mod:`.cli`), :func:`.pipeline.postprocess_run`,
and :class:`.pipeline.ShotProcessor` for ``btfrig batch``. The stand-in renderer and synthetic
runs with exact truth its tests use live in :mod:`btfrig.testing`.

May import: the bottom modules only (never ``rig``, ``sim``, ``acquisition``, ``compress`` or
``pipeline``): it reads the run directory through ``btfrig.runformat`` and writes the stack
through ``btfrig.stackformat``.
"""
