"""``btfrig report RUN``: one self-contained HTML file a lab operator opens in a browser.

Sections: sampling on the hemisphere (measured / flagged / missing shots), the schedule's
timeline with predicted vs. measured rig time (journal; :mod:`btfrig.pipeline.rigtime`),
registration residuals per view elevation and the colour chart's CIEDE2000 per patch
(postprocess summary), the compressed BTF's ratio and PSNR and the exported ``.btf``'s
fidelity (:mod:`btfrig.pipeline.fidelity`), eigenvalue decay per view slot (seed Fig. 5.8,
from the stack), original / reconstructed / difference images (seed Fig. 5.7, stack vs.
compressed BTF and export) and the codec trade table. Plots are embedded base64 PNGs; a
section whose input is absent says so instead of failing, and a product that
``artefacts.json`` lists but that had to be searched for is named in the overview.
"""

from __future__ import annotations

import base64
import datetime
import html
import json
import logging
import os
from pathlib import Path

import numpy as np

from btfrig.fileio import atomic_write
from btfrig.frames import angles_from_dir
from btfrig.pipeline import plots
from btfrig.pipeline.reportdata import (chart_delta_e, find_artefacts, pick_slots, read_journal,
                                        registration_residuals, shot_status, slot_eigenvalues, timeline)
from btfrig.pipeline.rigtime import rig_time

log = logging.getLogger(__name__)

__all__ = ["build_report", "render_html"]

_CSS = """body{font-family:sans-serif;max-width:1150px;margin:1em auto;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.6em}
img{max-width:100%}.absent{color:#8a4b00;background:#fff4e0;padding:.4em .7em;border-left:4px solid #f28e2b}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:.2em .6em;text-align:right}
th{background:#f0f0f0}.kv td{text-align:left}.note{color:#555;font-size:.9em}"""

#: Compute the fidelity in the report when no ``fidelity.json`` exists, up to this many texels (V*L*H*W).
FIDELITY_MAX_TEXELS = 64_000_000


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _absent(why: str) -> str:
    return f'<p class="absent">Not available: {html.escape(why)}</p>'


def _table(rows: list[dict]) -> str:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)

    def cell(v):
        if isinstance(v, float):
            v = f"{v:.4g}"
        return f"<td>{html.escape('' if v is None else str(v))}</td>"
    body = "".join("<tr>" + "".join(cell(r.get(c)) for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt_s(s):
    if s is None:
        return "unknown"
    if s >= 3600:
        return f"{s:.0f} s ({s / 3600:.2f} h)"
    return f"{s:.1f} s ({s / 60:.1f} min)" if s >= 60 else f"{s:.2f} s"


def _section(title, fn):
    """Run one section builder; an exception becomes a plain 'not available' line, not a failure."""
    try:
        body = fn()
    except Exception as exc:  # noqa: BLE001 - a broken input must not stop the other sections
        log.warning("report section %r failed: %s", title, exc)
        body = _absent(f"{type(exc).__name__}: {exc}")
    return f"<h2>{html.escape(title)}</h2>\n{body}\n"


def _pct(x):
    return f"{100 * x:+.1f} %"


def render_html(run_dir, *, stack=None, summary=None, compressed=None, exported=None, trade=None,
                fidelity=None, n_directions: int = 3, viewer_href: str | None = None,
                render_png: bytes | None = None, render_caption: str = "") -> str:
    """The report for ``run_dir`` as an HTML string (see :func:`build_report`); ``viewer_href``: a link
    to the interactive viewer page, relative to the report; ``render_png``: a rendered preview of the
    material (``btfrig render``), embedded with ``render_caption``."""
    art = find_artefacts(run_dir, stack=stack, summary=summary, compressed=compressed, exported=exported,
                         trade=trade, fidelity=fidelity)
    records = read_journal(art.run)
    st = None
    if art.stack is not None:
        from btfrig.stackformat import open_stack

        st = open_stack(art.stack)
    summ = json.loads(art.summary.read_text()) if art.summary is not None else None
    parts = []

    def overview():
        tl = timeline(records)
        rows = [("run", art.run), ("run id", tl["run_id"]), ("exit status", tl["exit_status"]),
                ("stack", art.stack or "none"), ("postprocess summary", art.summary or "none"),
                ("compressed BTF", art.compressed or "none"), ("exported .btf", art.exported or "none")]
        if st is not None:
            rows.append(("stack shape (V, L, H, W, 3)", st.shape))
        notes = "".join(f'<p class="absent">{html.escape(n)}</p>' for n in art.notes)
        link = (f'<p>Interactive viewer (texture at any view/light, ABRDF of a texel, tone mapping, tiling): '
                f'<a id="viewer-link" href="{html.escape(viewer_href)}">{html.escape(viewer_href)}</a></p>'
                if viewer_href else "")
        preview = (f'<figure id="render-preview">{_img(render_png, "the material rendered with Mitsuba 3")}'
                   f'<figcaption>{html.escape(render_caption)}</figcaption></figure>' if render_png else "")
        return notes + link + '<table class="kv">' + "".join(
            f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>" for k, v in rows) + "</table>" + preview

    def sampling():
        ok = np.asarray(st.shot_ok[...]) if st is not None else None
        vd, ld, status = shot_status(records, shot_ok=ok)
        note = "" if st is not None else _absent("no normtexture stack, so flagged shots cannot be told apart")
        return note + _img(plots.plot_sampling(vd, ld, status), "sampling on the hemisphere")

    def schedule():
        tl = timeline(records)
        if not len(tl["actual_t_s"]):
            return _absent("the journal has no shot records yet")
        rt = rig_time(art.run, records)
        pred = rt["predicted"]
        n = len(rt["measured_t_s"])
        txt = (f"<p>Rig time ({rt['clock']}"
               + (": each frame's simulated trigger time, <code>sim_time_s</code> in the journal"
                  if rt["clock"] == "simulated clock" else "") + f"): "
               f"{_fmt_s(rt['before_first_s'] + rt['measured_frames_s'])} from the start to the last frame, of "
               f"which {_fmt_s(rt['before_first_s'])} before the first frame (homing, lamp warm-up, auto-exposure) "
               f"and {_fmt_s(rt['measured_frames_s'])} for the {n} frames.")
        if pred is not None:
            frames_pred = pred["total_s"] - pred["trigger_s"][0]
            txt += (f" Predicted for the frames (the plan's poses and the run's {pred['n_brackets']} exposures per "
                    f"shot, every frame counted: {pred['n_frames'] // pred['n_brackets']} shots x "
                    f"{pred['n_brackets']} = {pred['n_frames']} frames"
                    + ("; the cameras of a capture group triggered together, the dry run's parallel model"
                       if pred.get("model") == "parallel" else "") + f"): {_fmt_s(frames_pred)}")
            if rt["relative_error"] is not None:
                txt += f", {_pct(rt['relative_error'])} against the measured rig time"
            txt += "."
        if not rt["comparable"]:
            txt += (" This simulated run's frames carry no simulated clock (<code>sim_time_s</code>) and it ran "
                    "sped up, so the times above are wall time, not rig time, and are not compared.")
        txt += "</p><p class=\"note\">"
        if tl["predicted_total_s"] is not None:
            txt += (f"The plan record's own figure (made before the auto-exposure, one exposure per shot): "
                    f"{_fmt_s(tl['predicted_total_s'])}. ")
        if tl["time_scale"] and rt["clock"] == "simulated clock":
            txt += (f"Wall clock: {_fmt_s(tl['actual_total_s'])} (the simulated rig ran {tl['time_scale']:g} x "
                    "faster than real time; a simulated run is bound by rendering, not by the rig). ")
        txt += f"{n} of {tl['n_frames_planned']} planned frames written.</p>"
        if pred is None:
            if tl["predicted_is_even"]:
                txt += "<p>The plan gives only the total predicted time: the dashed line spreads it evenly.</p>"
            return txt + _img(plots.plot_timeline(tl["actual_t_s"], predicted_t_s=tl["predicted_t_s"],
                                                  events=tl["events"]), "timeline")
        wall = np.asarray(tl["actual_t_s"], np.float64)
        events = [(float(np.interp(t, wall, rt["measured_t_s"])), label) for t, label in tl["events"]]
        return txt + _img(plots.plot_timeline(rt["measured_t_s"], predicted_t_s=rt["predicted_t_s"], events=events,
                                              xlabel=f"rig time since start [min] ({rt['clock']})"), "timeline")

    def compression():
        if art.compressed is None:
            return _absent("no compressed BTF file (run `btfrig compress`, or pass --btf)")
        fid = json.loads(art.fidelity.read_text()) if art.fidelity is not None else None
        computed = ""
        stale = fid is not None and (fid.get("compressed", {}).get("file") != art.compressed.name or (
            art.exported is not None and (fid.get("exported") or {}).get("file") != art.exported.name))
        if fid is None or stale:  # none, or it describes other files than the ones shown here
            if st is None:
                return _absent("no fidelity.json and no normtexture stack to measure the files against")
            if np.prod(st.shape[:4]) > FIDELITY_MAX_TEXELS:
                return _absent(f"no fidelity.json, and the stack ({st.shape}) is too large to measure here")
            from btfrig.pipeline.fidelity import compression_fidelity

            fid = compression_fidelity(art.stack, art.compressed, art.exported)
            computed = " (measured now, for this report)"
        from btfrig.pipeline.fidelity import fidelity_lines

        lines = fidelity_lines(fid)
        return ("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in lines) + "</ul>"
                f"<p class=\"note\">Every usable shot decoded from each file and compared texel by texel{computed}; "
                "the .btf is read back through <code>btfrig.open</code> (btfrig's Bonn UBO2014 reader). The ratio "
                "is against the stack stored as float16.</p>")

    def missing_slots():
        """The missing-slot map: the compressed file's marks, else the stack's (docs/missing-slots.md)."""
        from btfrig.compress.missing import METHOD_TEXT

        src, mask, vd, ld = None, None, None, None
        if art.compressed is not None:
            import btfrig

            btf = btfrig.open(art.compressed)
            if btf.missing is not None:
                src, mask = f"the compressed file {art.compressed.name}", btf.missing.mask
                vd, ld = btf.view_dir, btf.light_dir
        if mask is None and st is not None:
            src, mask = "the normtexture stack", st.missing_mask()
            vd, ld = st.nominal_view_dir, st.nominal_light_dir
        if mask is None:
            return _absent("no normtexture stack and no compressed file that marks its missing slots")
        n = int(mask.sum())
        if not n:
            return (f'<p id="missing-slots">No missing slot: every one of the {mask.size} slots has valid data '
                    f"({html.escape(src)}).</p>")
        views = int(mask.any(axis=1).sum())
        txt = (f'<p id="missing-slots">{n} of {mask.size} slots ({100 * n / mask.size:.1f} %, in {views} of '
               f"{mask.shape[0]} view slots) had no valid data (flagged, never taken, or no valid texel), as "
               f"{html.escape(src)} marks them. They were not compressed as black: they are "
               f"<b>{html.escape(METHOD_TEXT)}</b>, in the compressed file, its decode and the Bonn export; "
               "<code>btfrig inspect FILE</code> lists them.</p>")
        return txt + _img(plots.plot_missing_map(mask, vd, ld, how="red: interpolated from measured lights"),
                          "missing-slot map")

    def residuals():
        if summ is None:
            return _absent("no postprocess summary JSON (run `btfrig postprocess RUN`)")
        got = registration_residuals(summ)
        if got is None:
            return _absent(f"{art.summary} has no registration residuals")
        return _img(plots.plot_residuals(*got), "registration residuals")

    def chart():
        if summ is None:
            return _absent("no postprocess summary JSON (run `btfrig postprocess RUN`)")
        got = chart_delta_e(summ)
        if got is None:
            return _absent(f"{art.summary} has no colour-chart CIEDE2000 values")
        return _img(plots.plot_delta_e(got[0], names=got[1]), "CIEDE2000 per patch")

    def eigen():
        if st is None:
            return _absent("no normtexture stack")
        slots = pick_slots(st.nominal_view_dir)
        return _img(plots.plot_eigenvalues(slot_eigenvalues(st, slots)), "eigenvalue decay")

    def recon():
        if st is None:
            return _absent("no normtexture stack")
        import btfrig
        from btfrig.compress.pvpca import slot_pca
        from btfrig.pipeline.fidelity import match_slots

        btf = btfrig.open(art.compressed) if art.compressed is not None else None
        exp = btfrig.open(art.exported) if art.exported is not None else None
        ok = np.asarray(st.shot_ok[...])
        file_c = (btf.encoded.params.get("components") if btf is not None else None)
        rows = []
        for v in pick_slots(st.nominal_view_dir)[:n_directions]:
            ls = np.flatnonzero(ok[v]) if ok[v].any() else np.arange(st.shape[1])
            ld = st.nominal_light_dir[ls]
            l_idx = int(ls[np.argmin(np.abs(np.degrees(angles_from_dir(ld)[0]) - 40))])
            vdir, ldir = np.asarray(st.view_dir[v, l_idx]), np.asarray(st.light_dir[v, l_idx])
            slot = st.view_slot(v)
            orig = slot[l_idx]
            recs = []
            if btf is not None:  # the file's reconstruction of this very shot, not an interpolation
                recs.append((f"{btf.method} file ({art.compressed.name})",
                             np.asarray(btf.slot_texture(v, l_idx), np.float32)))
            if exp is not None:  # the export's slot with the same nominal directions
                ev = int(match_slots(st.nominal_view_dir[v], exp.view_dir)[0])
                el = int(match_slots(st.nominal_light_dir[l_idx], exp.light_dir)[0])
                recs.append((f"exported {art.exported.name}", np.asarray(exp.slot_texture(ev, el), np.float32)))
            for c in (8, 4, 2):
                if c < st.shape[1] and c != file_c:
                    mean, comps, weights, _ = slot_pca(slot.reshape(st.shape[1], -1), components=c)
                    recs.append((f"per-view PCA, c={len(comps)}", (mean + weights[l_idx] @ comps).reshape(orig.shape)))
            tv, pv = np.degrees(angles_from_dir(vdir))
            tl_, pl = np.degrees(angles_from_dir(ldir))
            rows.append((f"view {v} ({tv:.0f},{pv:.0f}) light {l_idx} ({tl_:.0f},{pl:.0f})", orig, recs))
        scale = plots.difference_scale(rows)
        note = ("" if btf is not None else _absent("no compressed BTF file: showing per-view PCA reconstructions "
                                                    "computed here only"))
        return (note + "<p>Per-view PCA columns are computed here from the stack for comparison (seed Fig. 5.7: "
                "16, 10, 5 components); with c at or above the number of lights the PCA is exact. "
                f"Difference images: length of the 8-bit sRGB error vector, linear from green (0) to red "
                f"({scale:.1f}/255, the 99th percentile of all the errors shown; larger errors are red too), "
                "the same scale in every panel (colour bar below).</p>"
                + _img(plots.plot_reconstruction(rows, scale=scale), "original reconstructed difference"))

    def trade_table():
        if art.trade is None:
            return _absent("no codec trade table (codec_trade.json; `btfrig demo` writes one)")
        data = json.loads(art.trade.read_text())
        rows = data["rows"] if isinstance(data, dict) else data
        if not rows:
            return _absent(f"{art.trade} is empty")
        views = data.get("view_slots") if isinstance(data, dict) else None
        of = data.get("stack_view_slots") if isinstance(data, dict) else None
        note = ("" if views is None or of is None or len(views) == of else
                f"<p>Measured on {len(views)} of the stack's {of} view slots (every light; slots "
                f"{html.escape(', '.join(map(str, views)))}, spread over elevation): the stack is too large to "
                "encode seven times here. The ratios of codecs with one basis for all views (fullpca, "
                "clusterpca, dfmf) are those of this subset.</p>")
        return note + _table(rows)

    for title, fn in (("Overview", overview), ("Sampling on the hemisphere", sampling),
                      ("Missing slots (no valid data: interpolated)", missing_slots),
                      ("Schedule: timeline, predicted vs. measured rig time", schedule),
                      ("Registration residuals per view elevation", residuals),
                      ("Colour chart: CIEDE2000 per patch", chart),
                      ("Compressed BTF and export: size and fidelity", compression),
                      ("Eigenvalue decay per view slot (per-view PCA, cf. seed Fig. 5.8)", eigen),
                      ("Original / reconstructed / difference (cf. seed Fig. 5.7)", recon),
                      ("Codec trade-off", trade_table)):
        parts.append(_section(title, fn))
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>btfrig report: "
            f"{html.escape(art.run.name)}</title><style>{_CSS}</style></head><body>\n"
            f"<h1>btfrig measurement report: {html.escape(art.run.name)}</h1><p>generated {now}</p>\n"
            + "".join(parts) + "</body></html>\n")


def build_report(run_dir, *, out=None, stack=None, summary=None, compressed=None, exported=None, trade=None,
                 fidelity=None, viewer=None, render=None) -> Path:
    """Write the HTML report for ``run_dir`` atomically and return its path.

    Parameters
    ----------
    run_dir : path
        A run directory (``journal.jsonl`` required; everything else optional).
    out : path, optional
        Output file (default ``RUN/report.html``).
    stack, summary, compressed, exported, trade, fidelity : path, optional
        Override the artefact paths found via ``RUN/artefacts.json`` (paths relative to the
        run) or the default names: the normtexture stack, the postprocess summary JSON, the
        compressed ``.btfz``, the exported Bonn ``.btf``, the codec trade table JSON and the
        demo's ``fidelity.json``.
    viewer : path, optional
        The ``btfrig view`` page to link to (default ``viewer.html`` beside the report, if there).
    render : path, optional
        A PNG material preview to embed (default ``render.png`` beside the report, if there).
    """
    out = Path(out) if out is not None else Path(run_dir) / "report.html"
    viewer = Path(viewer) if viewer is not None else out.parent / "viewer.html"
    href = Path(os.path.relpath(viewer.resolve(), out.resolve().parent)).as_posix() if viewer.exists() else None
    render = Path(render) if render is not None else out.parent / "render.png"
    png = render.read_bytes() if render.is_file() and render.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" else None
    text = render_html(run_dir, stack=stack, summary=summary, compressed=compressed, exported=exported,
                       trade=trade, fidelity=fidelity, viewer_href=href, render_png=png,
                       render_caption=f"{render.name}: the compressed BTF on a sphere, rendered with Mitsuba 3 "
                                      "(btfrig render)")
    with atomic_write(out, "w") as f:
        f.write(text)
    log.info("report written to %s", out)
    return out
