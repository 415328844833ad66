"""Colour calibration: camera RGB (white-referenced) -> linear sRGB (D65) from the ColorChecker shot.

The chart sits in the holder opening (``btfrig.holder.chart_patch_centres``); after
registration and white referencing each patch's camera RGB is the mean over its central
part. Reference values are the chart's spectral reflectances under the lamp's spectrum
(from the run's ``sim.lamp`` section when present, else D65), via CIE 1931 XYZ and CAT02
to D65, in linear sRGB (:func:`btfrig.postprocess.spectra.reference_srgb`).

Candidate corrections (:data:`METHODS`, colour-science) are compared by leave-patches-out
cross-validation: the patches are dealt into ``min(N, 24)`` folds (patch i into fold i mod k; for
the 24-patch chart that is leave-one-out), each fold is predicted by a fit on the others and
scored with CIEDE2000; the candidate with the lowest mean held-out dE00 wins and is refitted on
all patches.

Conditioning: before a candidate is fitted its design (the N x T matrix of expanded camera
RGB terms) is checked. A relative smallest singular value below :data:`MIN_RELATIVE_SV`
(condition number above 1e6) or fewer than ``T + 4`` patches means the least-squares fit is
near-singular (a chart of near-greys, a saturated shot): the candidate is refused with a
one-line message in the result's ``refused``, and when every candidate is refused
:class:`ColourFitError` is raised instead of returning a fit. Only corrections homogeneous of degree 1 are candidates by default (linear
3x3, root-polynomial), because normtexture values scale with cos(theta_l) and exposure:
a correction that is not scale-invariant would give a colour shift that depends on
the light direction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from btfrig.errors import BtfrigError
from btfrig.holder import DEFAULT_HOLDER, HolderLayout, chart_patch_centres
from btfrig.postprocess.planes import from_planes, to_planes

log = logging.getLogger(__name__)

__all__ = ["METHODS", "ColourCorrection", "ColourFitError", "fit_colour_correction", "design_conditioning",
           "finite_step_sigma", "delta_e00", "patch_means", "MIN_RELATIVE_SV"]

#: A design whose smallest singular value is below this fraction of its largest is near-singular.
MIN_RELATIVE_SV = 1e-6
#: Folds of the leave-patches-out cross-validation, at most.
MAX_FOLDS = 24


class ColourFitError(BtfrigError, ValueError):
    """No candidate correction could be fitted (too few patches, every design near-singular)."""

#: name -> (colour-science method, kwargs, homogeneous of degree 1)
METHODS = {
    "cheung2004-3": ("Cheung 2004", {"terms": 3}, True),
    "finlayson2015-rp2": ("Finlayson 2015", {"degree": 2, "root_polynomial_expansion": True}, True),
    "finlayson2015-rp3": ("Finlayson 2015", {"degree": 3, "root_polynomial_expansion": True}, True),
    "vandermonde-1": ("Vandermonde", {"degree": 1}, False),
}


def delta_e00(srgb_a, srgb_b) -> np.ndarray:
    """CIEDE2000 between linear sRGB colours (..., 3) (D65, reflectance factor: white = 1)."""
    import colour

    def lab(c):
        xyz = colour.RGB_to_XYZ(np.asarray(c, np.float64), "sRGB", apply_cctf_decoding=False)
        return colour.XYZ_to_Lab(xyz, colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"])

    return colour.delta_E(lab(srgb_a), lab(srgb_b), method="CIE 2000")


@dataclass
class ColourCorrection:
    """A fitted correction. ``apply`` maps camera RGB (..., 3) to linear sRGB (D65)."""

    method: str
    matrix: np.ndarray
    heldout_de00: np.ndarray = field(default_factory=lambda: np.zeros(0))
    candidates: dict = field(default_factory=dict)
    patch_names: list = field(default_factory=list)
    conditioning: dict = field(default_factory=dict)
    refused: dict = field(default_factory=dict)

    def apply(self, rgb) -> np.ndarray:
        """The correction applied to camera RGB (..., 3); float32 in, float32 out.

        ``cheung2004-3`` and ``finlayson2015-rp2`` (the default) are evaluated here in
        float32 as one matrix product over the expanded terms, in blocks (a 1024 x 1024 texture
        in about 15 ms instead of colour-science's float64 path's 0.15 s); they agree with
        colour-science to float32 rounding (tests/test_pp_colourcal.py). Other methods go
        through colour-science.
        """
        import colour

        name, kw, _ = METHODS[self.method]
        rgb = np.asarray(rgb)
        if self._fast(rgb):
            return _fast_eval(self.method, np.asarray(self.matrix, np.float32), rgb)[0]
        out = colour.characterisation.apply_matrix_colour_correction(
            rgb.reshape(-1, 3).astype(np.float64), self.matrix, method=name, **kw)
        return out.reshape(rgb.shape).astype(rgb.dtype if rgb.dtype.kind == "f" else np.float32)

    def step_sigma(self, rgb, sigma) -> np.ndarray:
        """The output's sigma (..., 3) float32 for independent input sigmas ``sigma`` (..., 3), by one finite
        step per channel: ``sqrt(sum_c |apply(rgb + sigma_c e_c) - apply(rgb)|^2)``.

        The fast methods (:meth:`apply`) evaluate only the terms a channel's step changes (about 6x
        cheaper than four corrections of a 1024 x 1024 texture, and free of the cancellation of
        subtracting two full corrections); other methods take the four corrections.
        """
        return self.apply_with_sigma(rgb, sigma, apply=False)[1]

    def apply_with_sigma(self, rgb, sigma, *, apply: bool = True):
        """``(apply(rgb), step_sigma(rgb, sigma))`` in one pass: the fast methods share the planes and
        the root terms (a 1024 x 1024 texture in about 35 ms, against 55 ms for the two calls).
        ``apply=False`` leaves the first None."""
        rgb = np.asarray(rgb, np.float32)
        sigma = np.asarray(sigma, np.float32)
        if self._fast(rgb):
            return _fast_eval(self.method, np.asarray(self.matrix, np.float32), rgb, sigma, apply=apply)
        base = self.apply(rgb)
        return (base if apply else None), finite_step_sigma(self.apply, rgb, sigma, base=base)

    def _fast(self, rgb) -> bool:
        return self.method in _FAST and rgb.dtype == np.float32 and rgb.shape[-1:] == (3,)

    def summary(self) -> dict:
        d = self.heldout_de00
        return {"method": self.method, "colour_space": "linear sRGB (D65)",
                "heldout_de00_mean": float(d.mean()) if d.size else None,
                "heldout_de00_max": float(d.max()) if d.size else None,
                "heldout_de00_per_patch": [round(float(x), 4) for x in d],
                "patches": len(d), "patch_names": list(self.patch_names),
                "conditioning": self.conditioning, "refused": self.refused,
                "candidates": {k: {"mean": float(v.mean()), "max": float(v.max())} for k, v in self.candidates.items()},
                "matrix": np.asarray(self.matrix).tolist()}


def finite_step_sigma(apply, rgb, sigma, base=None) -> np.ndarray:
    """``sqrt(sum_c |apply(rgb + sigma_c e_c) - apply(rgb)|^2)`` (..., 3) float32 by four evaluations of
    ``apply`` (three when ``base``, ``apply(rgb)``, is given): any correction's one-sigma step."""
    rgb = np.asarray(rgb, np.float32)
    sigma = np.asarray(sigma, np.float32)
    base = apply(rgb) if base is None else np.asarray(base, np.float32)
    var = np.zeros(base.shape, np.float32)
    for c in range(3):
        step = rgb.copy()
        step[..., c] += sigma[..., c]
        d = apply(step) - base
        var += d * d
    return np.sqrt(var).astype(np.float32)


_FAST = ("cheung2004-3", "finlayson2015-rp2")
#: The root terms of ``finlayson2015-rp2`` after R, G, B: colour-science's spow(R G, 1/2), spow(G B, 1/2),
#: spow(R B, 1/2), as channel pairs.
_RP2_PAIRS = ((0, 1), (1, 2), (0, 2))


def _spow_half(p, out=None) -> np.ndarray:
    """sign(p) sqrt(|p|) (colour-science's ``spow(p, 1/2)``), float32, into ``out`` (not ``p`` itself).

    A block with no negative (or NaN) value, the common case, takes the square root alone: the same values
    (``-0.0`` included), two passes fewer (the colour step with its one-sigma steps 0.032-0.033 -> 0.027-0.029
    CPU-s at 1024^2 on the 6 MP benchmark shot, in-process medians of 9).
    """
    if p.size and p.min() >= 0:
        return np.sqrt(p, out=out)
    q = np.sqrt(np.abs(p, out=out), out=out)
    return np.copysign(q, p, out=q)


#: Texels per block of the fast paths: their dozen scratch planes stay in the cache (about 1.7x
#: cheaper at 1024 x 1024 than whole planes, which go through memory at every step).
CHUNK_TEXELS = 65536


def _fast_eval(method, ccm, rgb, sigma=None, *, apply: bool = True):
    """``(apply(rgb), step sigma)`` of a fast method, each None where not asked (``apply``; ``sigma``).

    The correction is linear in its terms, so each channel's one-sigma step changes the output by the
    matrix's columns times the change of the terms that contain the channel: its own term by
    ``sigma_c`` and, for the root polynomial, the two root terms of its pairs. Only those terms are
    evaluated (float32), the difference is formed per term, not as the difference of two full
    corrections, and the root terms are shared by the correction and the step. Blocks of
    :data:`CHUNK_TEXELS` texels.
    """
    shape = np.shape(rgb)
    x_all = to_planes(rgb)
    s_all = to_planes(sigma) if sigma is not None else None
    n = x_all.shape[1]
    rp2 = method != "cheung2004-3"
    out = np.empty((3, n), np.float32) if apply else None
    sig = np.empty((3, n), np.float32) if s_all is not None else None
    m = max(min(CHUNK_TEXELS, n), 1)
    six = np.empty((6, m), np.float32)  # the expanded terms: R, G, B and the three roots
    terms, d, var, o = (np.empty((3, m), np.float32) for _ in range(4))
    xc, p = np.empty(m, np.float32), np.empty(m, np.float32)
    if rp2:
        roots = six[3:]
        steps = []  # per channel: the pairs that contain it, and the matrix columns of its changed terms
        for c in range(3):
            ks = [k for k, (a, b) in enumerate(_RP2_PAIRS) if c in (a, b)]
            steps.append((ks, np.ascontiguousarray(ccm[:, [c] + [3 + k for k in ks]])))
    else:
        lin = np.ascontiguousarray(ccm[:, :3])
        lin2 = lin * lin
    for i in range(0, n, CHUNK_TEXELS):
        j = min(i + CHUNK_TEXELS, n)
        if j - i != m:
            m = j - i
            six, terms, d, var, o = (a[:, :m] for a in (six, terms, d, var, o))
            roots = six[3:]
            xc, p = xc[:m], p[:m]
        x = x_all[:, i:j]
        s = s_all[:, i:j] if s_all is not None else None
        if not rp2:
            if apply:
                out[:, i:j] = np.matmul(lin, x, out=o)
            if s is not None:  # linear: the steps are the matrix's columns times sigma
                np.multiply(s, s, out=d)
                sig[:, i:j] = np.sqrt(np.matmul(lin2, d, out=var), out=var)
            continue
        six[:3] = x
        for k, (a, b) in enumerate(_RP2_PAIRS):
            _spow_half(np.multiply(x[a], x[b], out=p), out=six[3 + k])
        if apply:
            out[:, i:j] = np.matmul(ccm, six, out=o)
        if s is None:
            continue
        var.fill(0.0)
        for c, (ks, cols) in enumerate(steps):
            terms[0] = s[c]
            np.add(x[c], s[c], out=xc)
            for q, k in enumerate(ks):
                a, b = _RP2_PAIRS[k]
                t = _spow_half(np.multiply(xc, x[b if c == a else a], out=p), out=terms[1 + q])
                t -= roots[k]
            np.matmul(cols, terms, out=d)
            np.multiply(d, d, out=d)
            var += d
        sig[:, i:j] = np.sqrt(var, out=var)
    return (from_planes(out, shape) if apply else None), (from_planes(sig, shape) if sig is not None else None)


def _fit(name, m_t, m_r):
    import colour

    meth, kw, _ = METHODS[name]
    return colour.characterisation.matrix_colour_correction(m_t, m_r, method=meth, **kw)


def _apply(name, ccm, rgb):
    import colour

    meth, kw, _ = METHODS[name]
    return colour.characterisation.apply_matrix_colour_correction(rgb, ccm, method=meth, **kw)


def design_conditioning(name, camera_rgb) -> dict:
    """Singular values of the fit's design for method ``name``: ``{"terms", "condition", "relative_min_sv"}``.

    The design is colour-science's expansion of the camera RGB (N, 3) into the method's terms (N, T);
    the least-squares fit is as well determined as this matrix is conditioned.
    """
    import colour

    meth, kw, _ = METHODS[name]
    x = colour.characterisation.polynomial_expansion(np.asarray(camera_rgb, np.float64), method=meth, **kw)
    sv = np.linalg.svd(x, compute_uv=False)
    rel = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    return {"terms": int(x.shape[1]), "condition": float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf"),
            "relative_min_sv": rel}


def _refusal(name, cond, n) -> str | None:
    if n < cond["terms"] + 4:  # each held-out fold's fit must still be overdetermined
        return f"{name}: {n} usable patches for {cond['terms']} terms (need {cond['terms'] + 4})"
    if not cond["relative_min_sv"] >= MIN_RELATIVE_SV:
        return (f"{name}: near-singular fit (design condition number {cond['condition']:.3g} > "
                f"{1 / MIN_RELATIVE_SV:.0g}): the chart's camera RGB do not span the correction's terms")
    return None


def fit_colour_correction(camera_rgb, reference_srgb, *, methods=None, homogeneous_only: bool = True,
                          mask=None, patch_names=None) -> ColourCorrection:
    """Pick and fit the best correction by leave-patches-out CIEDE2000 (module docstring).

    Parameters
    ----------
    camera_rgb : ndarray (N, 3)
        White-referenced camera RGB of the patches (perfect white about 1).
    reference_srgb : ndarray (N, 3)
        Their reference linear sRGB (D65).
    methods : sequence of str, optional
        Keys of :data:`METHODS` (default: all, homogeneous ones only unless told otherwise).
    mask : ndarray (N,) bool, optional
        Patches usable for fitting (e.g. unsaturated, found); the others are ignored.
    patch_names : sequence of str, optional
        Names of the N patches (kept for the usable ones in the result).

    Returns
    -------
    ColourCorrection with ``heldout_de00`` (per usable patch) of the chosen method, each
    candidate's design ``conditioning`` and the ``refused`` candidates with their reason.

    Raises
    ------
    ColourFitError
        Fewer than 8 usable patches, or every candidate's design is near-singular.
    """
    m_t = np.asarray(camera_rgb, np.float64)
    m_r = np.asarray(reference_srgb, np.float64)
    if m_t.shape != m_r.shape or m_t.ndim != 2 or m_t.shape[1] != 3:
        raise ValueError(f"colour calibration: camera_rgb {m_t.shape} and reference {m_r.shape} must be (N, 3)")
    use = np.all(np.isfinite(m_t), axis=1) if mask is None else np.asarray(mask, bool) & np.all(np.isfinite(m_t), 1)
    names_p = [str(x) for x in (patch_names if patch_names is not None else range(len(m_t)))]
    names_p = [x for x, u in zip(names_p, use) if u]
    m_t, m_r = m_t[use], m_r[use]
    n = len(m_t)
    if n < 8:
        raise ColourFitError(f"colour calibration: only {n} usable chart patches (need 8)")
    names = list(methods) if methods else [k for k, v in METHODS.items() if v[2] or not homogeneous_only]
    k = min(n, MAX_FOLDS)
    fold = np.arange(n) % k
    scores, conds, refused = {}, {}, {}
    for name in names:
        conds[name] = design_conditioning(name, m_t)
        why = _refusal(name, conds[name], n)
        if why is not None:
            refused[name] = why
            log.warning("colour calibration: %s", why)
            continue
        pred = np.empty_like(m_r)
        for f in range(k):
            test = fold == f
            ccm = _fit(name, m_t[~test], m_r[~test])
            pred[test] = _apply(name, ccm, m_t[test])
        scores[name] = np.asarray(delta_e00(pred, m_r))
        log.debug("colour %s: held-out dE00 mean %.3f max %.3f", name, scores[name].mean(), scores[name].max())
    if not scores:
        raise ColourFitError("colour calibration refused: " + "; ".join(refused.values()))
    best = min(scores, key=lambda x: scores[x].mean())
    return ColourCorrection(best, _fit(best, m_t, m_r), scores[best], scores, names_p, conds, refused)


def patch_means(texture, valid, region, *, layout: HolderLayout = DEFAULT_HOLDER, inner: float = 0.6,
                centres=None, patch_size: float | None = None):
    """Mean RGB (P, 3) over the central ``inner`` fraction of each patch of a rectified chart image.

    ``texture`` (R, R, 3) covers ``region``, the plane square ``(x0, y0, size)`` (metres) it was rectified
    to. ``centres`` (P, 2) and ``patch_size`` (metres) give the chart's patches (default: the holder's
    24-patch ColorChecker, :func:`btfrig.holder.chart_patch_centres`); patches with fewer than 4 valid
    texels come back NaN.
    """
    x0, y0, size = region
    res = texture.shape[0]
    s = size / res
    centres = chart_patch_centres(layout) if centres is None else np.asarray(centres, float)
    out = np.full((len(centres), 3), np.nan)
    hw = (layout.chart_patch if patch_size is None else float(patch_size)) * inner / 2
    for p, (px, py) in enumerate(centres):
        j0, j1 = int(np.ceil((px - hw - x0) / s)), int(np.floor((px + hw - x0) / s))
        i0, i1 = int(np.ceil((y0 - (py + hw)) / s)), int(np.floor((y0 - (py - hw)) / s))
        t = texture[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)].reshape(-1, 3)
        v = valid[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)].ravel()
        if v.sum() >= 4:
            out[p] = t[v].mean(axis=0)
    return out
