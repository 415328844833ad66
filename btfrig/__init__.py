"""btfrig: measure bidirectional texture functions (BTFs) of flat material samples.

Subpackages, with dependencies pointing down only (docs/architecture.md, checked by
tests/test_layering.py):

- ``btfrig.pipeline``: the demo, Dask batches, the report (wires everything below).
- ``btfrig.acquisition``: pose solving, plans, scheduling, auto-exposure, the run engine.
- ``btfrig.sim``: simulated devices on the rig's protocols and the Mitsuba-rendered camera.
- ``btfrig.rig``: device interface, drivers, rig kinematics, the station.
- ``btfrig.postprocess``: raw decoding, HDR, calibration, registration, normtextures.
- ``btfrig.compress``: BTF codecs, BTF files, evaluation.
- ``btfrig.testing``: stand-ins with exact truth for tests and benchmarks (no production module
  imports it).

The bottom layer, hardware-free and shared by all: :mod:`btfrig.frames`, :mod:`btfrig.holder`,
:mod:`btfrig.sampling`, :mod:`btfrig.config`, :mod:`btfrig.errors`, :mod:`btfrig.fileio`,
:mod:`btfrig.resources`, :mod:`btfrig.runformat`, :mod:`btfrig.stackformat` and
:mod:`btfrig.progress`. Command modules (:mod:`btfrig.cli`, every ``btfrig.*.cli``) sit on top.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from btfrig.compress.evaluate import BTF

from btfrig._version import __version__  # noqa: F401  (re-exported)


def open(path: str | os.PathLike) -> BTF:  # noqa: A001 - mirrors the documented ``btfrig.open`` API
    """Open a BTF file (native ``.btfz`` or Bonn ``.btf``) and return a BTF object.

    See :func:`btfrig.compress.btffile.open_btf` and :class:`btfrig.compress.evaluate.BTF`
    (``texture``, ``texture_deg``, ``eval``). A missing or damaged file raises a
    :class:`btfrig.errors.FileFormatError` naming the file.
    """
    from btfrig.compress.btffile import open_btf

    return open_btf(path)
