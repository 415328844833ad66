"""Small analytic BTF files for the rendering tests (written without the rig: exact, noise-free).

Values are reflectance factors on the H2 sampling (81 x 81 directions): ``lambert_btf`` is
``albedo * cos(theta_l)`` (a Lambertian of that albedo), ``aniso_btf`` multiplies it by
``1 + a cos(2 phi_l)`` (brighter lit along +-x than along +-y: a material with a direction),
``glossy_btf`` adds a Phong lobe around the mirror direction of the view.
"""

from __future__ import annotations

import numpy as np

from btfrig.compress.btffile import write_btf
from btfrig.compress.codecs import encode
from btfrig.testing.woven import sampling_directions


def _write(path, values, *, res: int, albedo):
    """A BTF whose every texel is ``albedo * values[l]`` for light l whatever the view (values (L,)), or
    ``albedo * values[v, l]`` (values (V, L))."""
    d = sampling_directions("h2")
    V = L = len(d)
    vals = np.broadcast_to(np.asarray(values, np.float32), (V, L))
    x = np.broadcast_to(vals[:, :, None, None, None] * np.asarray(albedo, np.float32), (V, L, res, res, 3)).copy()
    enc = encode(x, method="pvpca", view_dir=d, light_dir=d, components=2, dtype="float32")
    write_btf(path, enc, meta={"material": "analytic (tests/render_helpers.py)"})
    return path


def lambert_btf(path, albedo=(0.6, 0.4, 0.2), *, res: int = 4):
    d = sampling_directions("h2")
    return _write(path, d[:, 2], res=res, albedo=albedo)


def aniso_btf(path, albedo=(0.5, 0.5, 0.5), *, a: float = 0.8, res: int = 4):
    d = sampling_directions("h2")
    phi = np.arctan2(d[:, 1], d[:, 0])
    return _write(path, d[:, 2] * (1 + a * np.cos(2 * phi)), res=res, albedo=albedo)


def glossy_btf(path, albedo=(0.5, 0.5, 0.5), *, exponent: float = 40.0, weight: float = 4.0, res: int = 4):
    d = sampling_directions("h2")
    mirror = d * np.array([-1.0, -1.0, 1.0])  # (V, 3): the mirror direction of each view
    lobe = np.clip(mirror @ d.T, 0, None) ** exponent  # (V, L)
    return _write(path, d[None, :, 2] * (0.1 + weight * lobe), res=res, albedo=albedo)


def woven_btf(path, *, res: int = 32, components: int = 8):
    """The synthetic woven material (:class:`~btfrig.testing.woven.WovenMaterial`) as a pvpca BTF."""
    from btfrig.testing.woven import WovenMaterial  # noqa: PLC0415

    d = sampling_directions("h2")
    x = WovenMaterial(resolution=res, periods=2, steps=24).render(d, d)
    enc = encode(x, method="pvpca", view_dir=d, light_dir=d, components=components, dtype="float16")
    write_btf(path, enc, meta={"material": "woven (synthetic)"})
    return path
