"""Decorrelated full-matrix factorization (DFMF), the codec of Bonn's UBO2014 ``.btf`` files.

RGB is converted to colour model 11 of ``btf.hh``: ``c0 = log(Y + eps)``,
``c1 = (U - eps) / Y``, ``c2 = (V - eps) / Y`` with ``eps = 1e-5`` and YUV the
(analogue PAL) transform whose inverse ``btf.hh`` hard-codes. Each channel is one
(V*L) x (H*W) matrix (rows ``view * L + light``, columns ``row * W + col``) factorized
by a truncated SVD without mean: ``C_ch ~ U_ch @ SxV_ch^T``.

``colour_model`` (option) picks the channels: 11 (above, the Bonn files' model) or 0
(plain linear RGB: each of R, G, B factorized as it is). Readers of UBO2014 files
(``btf.hh``) clamp decoded RGB to [0, 1] in model 11 only; to keep HDR data intact the
model-11 encoder divides the input by ``rgb_scale`` (the data maximum, at least 1; 1
when the data fit in [0, 1]) and the decoder multiplies it back. Model 0 needs no
scale (``rgb_scale`` is 1): public readers return its values as they are, and it keeps
black shadows that the log of model 11 spends components on.
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.compress.codecbase import Encoded, texel_index
from btfrig.compress.fullpca import IN_MEMORY_LIMIT, truncated_svd
from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["DFMF", "FloatOverflow", "rgb_to_model11", "model11_to_rgb", "YUV_TO_RGB", "RGB_TO_YUV", "EPS", "COLOUR_MODELS"]

EPS = 1e-5
#: colour models of the DFMF channels: 0 = linear RGB, 11 = log Y, U/Y, V/Y (btf.hh)
COLOUR_MODELS = (0, 11)
# btf.hh YUVToRGB rows (R, G, B) applied to (Y, U, V)
YUV_TO_RGB = np.array([[1.0, 0.0, 1.13983], [1.0, -0.39465, -0.5806], [1.0, 2.03211, 0.0]])
RGB_TO_YUV = np.linalg.inv(YUV_TO_RGB)


class FloatOverflow(ConfigError):
    """The factors do not fit the requested float16 (a one-line user error; a ``ValueError``, as before)."""


def rgb_to_model11(rgb):
    """(..., 3) linear RGB (already divided by ``rgb_scale``) -> (..., 3) colour model 11.

    Negative channels are set to 0 first: model 11 cannot hold them (``btf.hh`` clamps its decode to
    [0, 1]), and with them the chroma ratios are unbounded: a dark texel whose luminance is below 0
    (a coloured dark-frame bias at grazing angles) has ``U / eps`` of order 1e3-1e4, and an 81 x 81
    BTF of such texels overflows float16 factors. Without negatives ``-0.5 Y <= U <= 3.9 Y`` and
    ``|V| <= 2.1 Y`` (the ratios at the primaries), so every channel is bounded (by ``|log(eps)| = 11.5``) and
    ``|SxV| <= 11.5 sqrt(V L)`` (932 for 81 x 81) fits float16.
    """
    rgb = np.clip(np.asarray(rgb, np.float64), 0.0, None)
    yuv = rgb @ RGB_TO_YUV.T
    y = np.clip(yuv[..., 0], 0.0, None)
    den = np.maximum(y, EPS)  # black texels: chroma ratio of a grey (0) instead of a division by 0
    return np.stack([np.log(y + EPS), (yuv[..., 1] - EPS) / den, (yuv[..., 2] - EPS) / den], axis=-1)


def _linear(rgb):
    """Colour model 0: the channels are linear RGB as they are."""
    return np.asarray(rgb, np.float32)


def model11_to_rgb(c, *, clamp: bool = False):
    """Inverse of :func:`rgb_to_model11`, as ``btf.hh`` does it (``clamp`` to [0, 1] like its reader)."""
    c = np.asarray(c, np.float32)
    with np.errstate(over="ignore", invalid="ignore"):  # damaged factors: non-finite, refused by the BTF
        y = np.exp(c[..., 0]) - np.float32(EPS)
        yuv = np.stack([y, c[..., 1] * y + np.float32(EPS), c[..., 2] * y + np.float32(EPS)], axis=-1)
        rgb = yuv @ YUV_TO_RGB.T.astype(np.float32)
    return np.clip(rgb, 0.0, 1.0) if clamp else rgb


class DFMF:
    """DFMF codec. Options: ``components`` (per channel, int or 3 ints), ``dtype``, ``out_of_core``,
    ``colour_model`` (11: log-luminance, the default; 0: linear RGB), ``rgb_scale`` (model 11: None =
    the data maximum when above 1, or a fixed divisor; 1 keeps values as they are and lets readers clip
    highlights above 1)."""

    name = "dfmf"

    def encode(self, src, *, components=16, dtype="float16", out_of_core=None,
               colour_model=11, rgb_scale=None) -> Encoded:
        V, L, H, W = src.V, src.L, src.H, src.W
        ks = [int(components)] * 3 if np.ndim(components) == 0 else [int(k) for k in components]
        if len(ks) != 3 or min(ks) < 1:
            raise ConfigError(f"dfmf: components must be one positive int or three, not {components!r}")
        if colour_model not in COLOUR_MODELS:
            raise ConfigError(f"dfmf: colour_model must be one of {COLOUR_MODELS}, not {colour_model!r}")
        to_channels = _linear if colour_model == 0 else rgb_to_model11
        if rgb_scale is not None and not (np.isfinite(rgb_scale) and rgb_scale > 0
                                          and (colour_model == 11 or rgb_scale == 1)):
            raise ConfigError(f"dfmf: rgb_scale {rgb_scale!r} must be a positive number (1 for colour model 0)")
        fixed = colour_model == 0 or rgb_scale is not None
        if out_of_core is None:
            out_of_core = V * L * H * W * 3 > IN_MEMORY_LIMIT
        if out_of_core:
            src.check_finite()
            arr = src.dask()
            scale = float(rgb_scale or 1.0) if fixed else float(max(1.0, arr.max().compute()))
            c11 = arr.map_blocks(lambda b: to_channels(b / scale).astype(np.float32), dtype=np.float32)
        else:
            c11 = np.empty((V, L, H, W, 3), np.float32)
            scale = float(rgb_scale or 1.0)
            for v in range(V):
                c11[v] = src.view_slot(v)
                if not fixed:
                    scale = max(scale, float(c11[v].max()))
            for v in range(V):
                c11[v] = to_channels(c11[v] / scale)
        arrays: dict[str, np.ndarray] = {}
        for ch in range(3):
            X = c11[..., ch].reshape(V * L, H * W)
            _, US, Vt = truncated_svd(X, components=ks[ch], error_target=None, center=False,
                                      out_of_core=out_of_core)
            # UBO2014 stores U (unit columns), the singular values S and S*V
            S = np.linalg.norm(US, axis=0)
            U = US / np.where(S > 0, S, 1)
            SxV = Vt.T * S
            if dtype == "float16" and (np.abs(SxV).max(initial=0) > 6e4 or np.abs(U).max(initial=0) > 6e4):
                raise FloatOverflow("dfmf: factors overflow float16; use dtype='float32'")
            sd = np.float16 if dtype == "float16" else np.float32
            arrays[f"u{ch}"] = U.astype(sd)
            arrays[f"s{ch}"] = S.astype(np.float32)
            arrays[f"sxv{ch}"] = SxV.astype(sd)
        return Encoded("dfmf", (V, L, H, W), arrays,
                       {"dtype": dtype, "components": ks, "rgb_scale": scale, "colour_model": colour_model})

    class Decoder:
        def __init__(self, enc: Encoded):
            self.shape = V, L, H, W = tuple(enc.shape)
            self.scale = np.float32(enc.params.get("rgb_scale", 1.0))
            self.model = enc.params.get("colour_model", 11)
            if self.model not in COLOUR_MODELS:
                raise ValueError(f"dfmf: unsupported colour model {self.model!r} (readable: {COLOUR_MODELS})")
            if not (np.isfinite(self.scale) and self.scale > 0):
                raise ValueError(f"dfmf: rgb_scale {self.scale} is not a positive finite number")
            self.u = [np.asarray(enc.arrays[f"u{c}"], np.float32) for c in range(3)]
            self.sxv = [np.asarray(enc.arrays[f"sxv{c}"], np.float32) for c in range(3)]
            for c in range(3):
                if self.u[c].shape[0] != V * L or self.sxv[c].shape[0] != H * W \
                        or self.u[c].shape[1] != self.sxv[c].shape[1]:
                    raise ValueError(f"dfmf: channel {c} factors have shapes {self.u[c].shape}, "
                                     f"{self.sxv[c].shape} for a {V}x{L}x{H}x{W} BTF")

        def texture(self, v: int, l: int) -> np.ndarray:
            V, L, H, W = self.shape
            c = np.stack([self.sxv[ch] @ self.u[ch][v * L + l] for ch in range(3)], axis=-1)
            return (self._rgb(c) * self.scale).reshape(H, W, 3)

        def reader_texture(self, v: int, l: int) -> np.ndarray:
            """Shot ``(v, l)`` as public UBO2014 readers (``btf.hh``) return it, times ``rgb_scale``:
            model 11 is clamped to [0, 1] before the scale, model 0 is returned as it is."""
            V, L, H, W = self.shape
            c = np.stack([self.sxv[ch] @ self.u[ch][v * L + l] for ch in range(3)], axis=-1)
            rgb = np.asarray(c, np.float32) if self.model == 0 else model11_to_rgb(c, clamp=True)
            return (rgb * self.scale).reshape(H, W, 3)

        def view_slot(self, v: int) -> np.ndarray:
            """Every light of view slot ``v`` as :meth:`texture` returns it: (L, H, W, 3) float32."""
            V, L, H, W = self.shape
            c = np.stack([self.u[ch][v * L:(v + 1) * L] @ self.sxv[ch].T for ch in range(3)], axis=-1)
            return (self._rgb(c) * self.scale).reshape(L, H, W, 3).astype(np.float32, copy=False)

        def reader_view_slot(self, v: int) -> np.ndarray:
            """Every light of view slot ``v`` as :meth:`reader_texture` returns it: (L, H, W, 3) float32."""
            V, L, H, W = self.shape
            c = np.stack([self.u[ch][v * L:(v + 1) * L] @ self.sxv[ch].T for ch in range(3)], axis=-1)
            rgb = c if self.model == 0 else model11_to_rgb(c, clamp=True)
            return (np.asarray(rgb, np.float32) * self.scale).reshape(L, H, W, 3)

        def _rgb(self, c):
            return np.asarray(c, np.float32) if self.model == 0 else model11_to_rgb(c)

        def texels(self, v, l, t) -> np.ndarray:
            V, L, H, W = self.shape
            t = texel_index(t, H, W)
            row = np.asarray(v, np.int64) * L + np.asarray(l, np.int64)
            c = np.stack([np.einsum("nk,nk->n", self.u[ch][row], self.sxv[ch][t]) for ch in range(3)], -1)
            return self._rgb(c) * self.scale
