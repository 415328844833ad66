"""Export to Bonn UBO2014 ``.btf`` with a measured fidelity: the colour model is chosen by PSNR.

UBO2014 files hold DFMF factors in one of two colour models (:mod:`~btfrig.compress.dfmf`):
0 (linear RGB, returned by public readers as it is, HDR included) and 11 (log-luminance,
clamped to [0, 1] by ``btf.hh``). The export stores values at their true scale in both
(``rgb_scale`` 1): what btf-extractor returns is the reflectance factor, and values above 1
are what model 11 loses. :func:`export_ubo2014` transcodes a BTF into the model asked for, or
into both (``"auto"``) and keeps the one whose decode, as a public reader returns it, is closer
to the source BTF: PSNR against the source's (clamped) decode over every measured shot,
peak = the source maximum.

A BTF of more than :data:`STREAM_VALUES` values per channel (81 x 81 at 256^2: 430 M) is
transcoded by :func:`~btfrig.compress.dfmfstream.encode_dfmf_models`: both colour models in
the same passes over the view slots, each slot decoded once per pass, and the PSNRs in one more
pass; memory stays that of a few slots and the sketches.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfrig.compress.codecbase import Encoded, blas_threads
from btfrig.compress.codecs import decoder, encode
from btfrig.compress.dfmf import DFMF, FloatOverflow
from btfrig.compress.missing import METHOD_TEXT
from btfrig.compress.source import DecodedSource
from btfrig.compress.ubo2014 import write_ubo2014
from btfrig.errors import ConfigError, UnusableOutputError

log = logging.getLogger(__name__)

__all__ = ["ExportResult", "export_ubo2014", "reader_psnr", "reader_psnrs", "check_ubo2014_layout",
           "ExportLayoutError", "COLOUR_MODEL_CHOICES", "STREAM_VALUES"]

COLOUR_MODEL_CHOICES = ("auto", "0", "11")
#: values per channel (V*L*H*W) above which the transcode streams over view slots
STREAM_VALUES = 64 * 2**20


@dataclass
class ExportResult:
    """What :func:`export_ubo2014` wrote: the chosen model, its ``rgb_scale`` and PSNR per model tried."""

    path: Path
    colour_model: int
    rgb_scale: float
    psnr_db: dict = field(default_factory=dict)  # {model: dB}
    components: list = field(default_factory=list)


def check_ubo2014_layout(btf) -> None:
    """Refuse, in one line, a BTF whose slots a UBO2014 file cannot hold (docs/samplings.md).

    The format lists the views, each with its own light list, and one DFMF matrix whose rows are
    the (view, light) pairs; ``btf.hh`` (and btf-extractor, built on it) takes the light list of
    the first view for all and requires ``rows = lights x lights``. So a file holds any views and
    any lights, different sets included, but as many views as lights, every pair of the product,
    one light list for all views (the nominal directions: per-shot measured ones are not kept).

    Raises
    ------
    ExportLayoutError
        A pair list (slots not measured cannot be marked) or a views != lights product.
    """
    V, L = btf.shape[:2]
    where = btf.path or "BTF"
    pairs = getattr(btf, "pairs", None)
    if pairs is not None:
        raise ExportLayoutError(f"{where}: holds a pair list ({len(pairs)} of its {V} x {L} view x light slots "
                                f"measured); UBO2014 stores every pair of a square product and cannot mark the "
                                f"others as not measured: export refused")
    if V != L:
        raise ExportLayoutError(f"{where}: {V} views x {L} lights; UBO2014 readers (btf.hh, btf-extractor) need as "
                                f"many views as lights (their matrix has lights x lights rows): export refused")


class ExportLayoutError(UnusableOutputError, ValueError):
    """A BTF whose view/light layout the export format cannot hold (one line)."""


def reader_psnr(btf, enc: Encoded) -> float:
    """PSNR (dB) of ``enc`` decoded as a public UBO2014 reader returns it (times ``rgb_scale``, 1 in
    exported files) against ``btf``'s clamped decode, over every shot; peak = the source maximum."""
    return reader_psnrs(btf, {0: enc})[0]


def reader_psnrs(btf, encs: dict) -> dict:
    """:func:`reader_psnr` of several DFMF encodings of ``btf`` (``{key: Encoded}``), in one pass
    that decodes each view slot of ``btf`` once; returns ``{key: dB}``."""
    decs = {}
    for key, enc in encs.items():
        dec = decoder(enc)
        if not isinstance(dec, DFMF.Decoder):
            raise ValueError(f"reader_psnr: needs a 'dfmf' encoding, not {enc.method!r}")
        decs[key] = dec
    from btfrig.compress.dfmfstream import default_workers, map_slots  # noqa: PLC0415

    V = btf.shape[0]
    sse, n, peak = dict.fromkeys(decs, 0.0), 0, 0.0

    def one(v):
        ref = btf.slot_textures(v)
        return ref.size, float(ref.max()), {key: float(np.square(dec.reader_view_slot(v) - ref, dtype=np.float64).sum())
                                            for key, dec in decs.items()}

    with blas_threads():  # once for the V slot decodes, not once per decode
        for size, top, errs in map_slots(one, V, default_workers() if V > 1 else 1):  # in slot order: reproducible
            n += size
            peak = max(peak, top)
            for key, e in errs.items():
                sse[key] += e
    if peak <= 0:
        raise UnusableOutputError(f"{btf.path}: decodes to zero everywhere (no light reached the camera in "
                                  "any shot?); nothing to export - check the run's postprocess summary")
    return {key: float("inf") if e == 0 else float(20 * np.log10(max(peak, 1e-12) / np.sqrt(e / n)))
            for key, e in sse.items()}


def _reusable(btf, model: int) -> bool:
    """Whether ``btf`` is already UBO2014's codec in ``model`` at true scale (written as it is)."""
    enc = btf.encoded
    if btf.missing is not None and btf.missing.count:
        return False  # re-encoded through slot_texture, which returns the fill (export_ubo2014 logs it)
    return (enc.method == "dfmf" and int(enc.params.get("colour_model", 11)) == model
            and float(enc.params.get("rgb_scale", 1.0)) == 1.0)


def _transcode(btf, model: int, components: int) -> Encoded:
    enc = btf.encoded
    if _reusable(btf, model):
        return enc
    log.info("transcoding %s -> dfmf model %d (%d components per channel)", enc.method, model, components)
    src = DecodedSource(btf.slot_texture, shape=btf.shape, view_dir=btf.view_dir, light_dir=btf.light_dir,
                        name=str(btf.path))
    try:
        return encode(src, method="dfmf", components=components, dtype="float16", colour_model=model, rgb_scale=1.0)
    except FloatOverflow:
        # model 0 keeps HDR as it is: factors of a BTF with highlights of several hundred in most shots exceed
        # half precision; UBO2014 files may hold float32 factors (element size 4), which every reader reads
        log.warning("dfmf model %d: factors overflow float16; writing float32 factors", model)
        return encode(src, method="dfmf", components=components, dtype="float32", colour_model=model,
                      rgb_scale=1.0)


def export_ubo2014(btf, path, *, colour_model: str | int = "auto", components: int = 16) -> ExportResult:
    """Write ``btf`` (a :class:`~btfrig.compress.evaluate.BTF`) as a UBO2014 ``.btf`` file at ``path``.

    Parameters
    ----------
    colour_model : "auto" | 0 | 11
        ``"auto"`` encodes both models and keeps the one with the higher PSNR against the source
        (a DFMF source at true scale is reused for its own model without re-encoding).
    components : int
        DFMF components per channel when transcoding (>= 1).

    Returns
    -------
    ExportResult
    """
    check_ubo2014_layout(btf)
    model = str(colour_model)
    if model not in COLOUR_MODEL_CHOICES:
        raise ConfigError(f"colour model must be one of {COLOUR_MODEL_CHOICES}, not {colour_model!r}")
    models = [0, 11] if model == "auto" else [int(model)]
    if btf.missing is not None and btf.missing.count:  # the Bonn format cannot mark them: say it here
        log.warning("%s: %d of %d slots are marked missing; the export holds them %s (a .btf cannot mark them)",
                    btf.path, btf.missing.count, btf.missing.mask.size, METHOD_TEXT)
    tried = {}
    V, L, H, W = btf.shape
    if V * L * H * W > STREAM_VALUES:
        encs = {m: btf.encoded for m in models if _reusable(btf, m)}
        todo = [m for m in models if m not in encs]
        if todo:
            from btfrig.compress.dfmfstream import encode_dfmf_models  # noqa: PLC0415

            log.info("transcoding %s -> dfmf models %s (%d components per channel), streamed over %d view slots",
                     btf.encoded.method, todo, components, V)
            encs.update(encode_dfmf_models(
                btf.slot_textures, btf.shape, models=todo, components=components, view_dir=btf.view_dir,
                light_dir=btf.light_dir, progress=lambda i, k: log.info("dfmf: pass %d of %d over the view slots done", i, k)))
        psnr = reader_psnrs(btf, encs)
        tried = {m: (psnr[m], encs[m]) for m in models}
    else:
        for m in models:
            with blas_threads():  # the transcode decodes every shot: limit the threads once, not per shot
                enc = _transcode(btf, m, components)
                tried[m] = (reader_psnr(btf, enc), enc)
    for m in models:
        log.info("colour model %d: PSNR %.2f dB against %s", m, tried[m][0], btf.path)
    best = max(tried, key=lambda m: tried[m][0])
    enc = tried[best][1]
    write_ubo2014(path, enc, meta=btf.meta)
    return ExportResult(Path(path), best, float(enc.params.get("rgb_scale", 1.0)),
                        {m: p for m, (p, _) in tried.items()}, list(enc.params.get("components", [])))
