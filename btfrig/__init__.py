"""btfrig: measure bidirectional texture functions (BTFs) of flat material samples.

Subpackages, with dependencies pointing down only:

- ``btfrig.rig``: device protocols, drivers, rig kinematics.
- ``btfrig.acquisition``: sampling schemes, pose solving, scheduling, the run engine and journal.
- ``btfrig.postprocess``: raw decoding, HDR, calibration, registration, normtextures.
- ``btfrig.compress``: PCA codecs, BTF files, evaluation.
- ``btfrig.sim``: simulated devices and the Mitsuba-rendered camera.

Shared, hardware-free modules at the top level: :mod:`btfrig.frames` (direction
conventions) and :mod:`btfrig.fileio` (atomic writes).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from btfrig.compress.evaluate import BTF

__version__ = "0.1.0"


def open(path: str | os.PathLike) -> BTF:  # noqa: A001 - mirrors the documented ``btfrig.open`` API
    """Open a BTF file (native ``.btfz`` or Bonn ``.btf``) and return a BTF object.

    See :func:`btfrig.compress.btffile.open_btf` and :class:`btfrig.compress.evaluate.BTF`
    (``texture``, ``texture_deg``, ``eval``). A missing or damaged file raises a
    :class:`btfrig.errors.FileFormatError` naming the file.
    """
    from btfrig.compress.btffile import open_btf

    return open_btf(path)
