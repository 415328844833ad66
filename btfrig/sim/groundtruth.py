"""Ground-truth BTF of a simulated material: the true normtexture stack, rendered texel by texel.

For each (view, light) pair of sample-local directions an *orthographic* Mitsuba sensor
traces, for every texel of the normtexture grid (:meth:`HolderLayout.texel_centres`),
rays that start on the reference plane at the texel (box-filtered over the texel's
area) and run along ``-view_dir``. Its ``to_world`` is the affine (sheared) map

    (x_c, y_c, z_c) -> -(s/2) x_c e_x + (s/2) y_c e_y - z_c view_dir + (h + near) view_dir

so that film column j / row i lands exactly on texel (i, j) of the plane ``z = 0``
(Mitsuba's orthographic film runs from camera +x at column 0 to -x, and +y at row 0).
The light is a ``directional`` emitter along ``-light_dir`` with the lamp's spectrum.
The film is a ``specfilm`` with the CIE 1931 matching functions, and values are divided
by the Y of a perfect white diffuser lit along the normal: reflectance factors, then
converted to linear sRGB (D65). A Lambertian surface of albedo a reads a cos(theta_l).

The heightfield is rendered over a padded patch (same surface, see
:func:`btfrig.sim.materials.heightfield`) without the holder, so rays near the opening's
edge see the material, not a wall: the ground truth is the material's BTF.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from btfrig.holder import DEFAULT_HOLDER
from btfrig.sim import spectral
from btfrig.sim.materials import Material, load_material
from btfrig.sim.scene import _tmpdir, sample_shapes
from btfrig.sim.variants import set_variant
from btfrig.stackformat import create_stack, finalize_stack, open_stack

log = logging.getLogger(__name__)

__all__ = ["GroundTruthRenderer", "groundtruth", "ortho_to_world"]

_PAD = 0.02  # metres of extra surface around the opening (relief depth x tan(75 deg) < 2 cm)
_LIFT = 0.01  # ray origins start this far above the plane along view_dir, metres


def ortho_to_world(view_dir, *, size: float, near: float = 1e-2) -> np.ndarray:
    """The orthographic sensor's affine ``to_world`` (4, 4) for a texel grid of side ``size``."""
    v = np.asarray(view_dir, np.float64)
    v = v / np.linalg.norm(v)
    if v[2] <= 1e-6:
        raise ValueError(f"groundtruth: view_dir {v.tolist()} is not above the sample plane")
    m = np.eye(4)
    m[:3, 0] = [-size / 2, 0, 0]
    m[:3, 1] = [0, size / 2, 0]
    m[:3, 2] = -v
    m[:3, 3] = (_LIFT + near) * v
    return m


class GroundTruthRenderer:
    """One loaded scene (material patch + orthographic XYZ sensor + directional light).

    Parameters
    ----------
    material : Material or str
    resolution : int
        Texels per side of the normtexture.
    spp : int
        Samples per texel.
    max_depth : int
        Path depth (interreflection inside the relief).
    lamp : dict, optional
        ``sim.lamp`` section (spectrum, temperature_k); irradiance is irrelevant (normalised).
    mesh_texels_per_mm : float
    """

    def __init__(self, material, *, resolution: int, spp: int = 64, max_depth: int = 4, lamp: dict | None = None,
                 mesh_texels_per_mm: float = 2.0, layout=DEFAULT_HOLDER):
        self.material = material if isinstance(material, Material) else load_material(material)
        self.resolution, self.spp, self.layout = int(resolution), int(spp), layout
        lamp = lamp or {"spectrum": "D65", "temperature_k": 6000.0}
        self.lamp_spd = spectral.lamp_spectrum(lamp["spectrum"], float(lamp["temperature_k"]))
        self.white_y = spectral.xyz_white_scale(self.lamp_spd)
        self.mi = mi = set_variant(spectral=True)
        cmfs = spectral.cie_xyz_cmfs()
        film = {"type": "specfilm", "width": self.resolution, "height": self.resolution, "rfilter": {"type": "box"},
                **{f"c{k}_{n}": spectral.mi_spectrum(cmfs[:, k]) for k, n in enumerate("xyz")}}
        tmp = _tmpdir()
        shapes = sample_shapes(self.material, texels_per_mm=float(mesh_texels_per_mm),
                               half_size=layout.opening_size / 2 + _PAD, tmp=tmp, prefix="gt")
        size = layout.opening_size
        integ = {"type": "path", "max_depth": int(max_depth)}
        self.scene = mi.load_dict({
            "type": "scene", "integrator": integ,
            "sensor": {"type": "orthographic", "to_world": mi.ScalarTransform4f(ortho_to_world([0, 0, 1], size=size)),
                       "film": film, "sampler": {"type": "multijitter", "sample_count": self.spp}},
            "light": {"type": "directional", "irradiance": spectral.mi_spectrum(self.lamp_spd),
                      "to_world": mi.ScalarTransform4f().look_at([0, 0, 0], [0, 0, -1], [0, 1, 0])},
            **shapes})
        self.params = mi.traverse(self.scene)
        self.size = size

    def render(self, view_dir, light_dir, *, seed: int = 0) -> np.ndarray:
        """Linear sRGB reflectance factors (R, R, 3) float32 for one (view, light) pair."""
        mi = self.mi = set_variant(spectral=True)  # another object may have switched it
        ld = np.asarray(light_dir, np.float64)
        ld = ld / np.linalg.norm(ld)
        if ld[2] <= 0:  # the light is below the horizon: nothing reaches the sample
            return np.zeros((self.resolution, self.resolution, 3), np.float32)
        self.params["sensor.to_world"] = mi.ScalarTransform4f(ortho_to_world(view_dir, size=self.size))
        up = [0, 0, 1] if abs(ld[2]) < 0.99 else [0, 1, 0]
        self.params["light.to_world"] = mi.ScalarTransform4f().look_at([0, 0, 0], (-ld).tolist(), up)
        self.params.update()
        xyz = np.array(mi.render(self.scene, seed=int(seed) & 0x7FFFFFFF), np.float64) / self.white_y
        return (xyz @ spectral.XYZ_TO_LINEAR_SRGB.T).astype(np.float32)


_WORKER_CACHE: dict = {}


def _render_view(path, v, kwargs, view_dir, light_dirs, seed):
    key = repr(sorted(kwargs.items(), key=str))
    r = _WORKER_CACHE.get(key)
    if r is None:
        r = _WORKER_CACHE[key] = GroundTruthRenderer(**kwargs)
    stack = open_stack(path, mode="r+")
    for l, ld in enumerate(light_dirs):
        tex = r.render(view_dir, ld, seed=seed + v * len(light_dirs) + l)
        stack.write_shot(v, l, tex, view_dir=view_dir, light_dir=ld)
    return v


def _dirs(s, what):
    d = np.asarray(getattr(s, "dirs", s), np.float64).reshape(-1, 3)
    if np.any(d[:, 2] <= 0):
        raise ValueError(f"groundtruth: {what} has directions at or below the sample plane")
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def groundtruth(material, sampling_view, sampling_light, resolution: int, *, dest, spp: int = 64,
                max_depth: int = 4, mesh_texels_per_mm: float = 2.0, lamp: dict | None = None, seed: int = 0,
                workers: int = 0, overwrite: bool = False, dtype: str = "float32") -> Path:
    """Render the true normtexture stack of ``material`` and return its path.

    Parameters
    ----------
    material : str or Material
        ``configs/materials`` name, YAML path or a Material.
    sampling_view, sampling_light : Sampling or array_like (n, 3)
        Sample-local unit directions (objects with ``.dirs`` are accepted).
    resolution : int
        Normtexture side, texels (over the holder's opening).
    dest : path-like
        The zarr stack to create (see :mod:`btfrig.stackformat`).
    workers : int
        0: render in this process (the llvm backend already uses every core); N > 0: a
        Dask local cluster of N single-threaded processes, one view slot per task, each
        process loading the scene once.
    """
    vd, ld = _dirs(sampling_view, "sampling_view"), _dirs(sampling_light, "sampling_light")
    mat = material if isinstance(material, Material) else load_material(material)
    size_mm = DEFAULT_HOLDER.opening_size * 1e3
    prov = {"source": "btfrig.sim.groundtruth", "material": mat.name, "spp": spp, "max_depth": max_depth,
            "mesh_texels_per_mm": mesh_texels_per_mm, "lamp": lamp or {"spectrum": "D65"}, "seed": seed}
    stack = create_stack(dest, nominal_view_dir=vd, nominal_light_dir=ld, resolution=resolution, dtype=dtype,
                         colour_space="linear sRGB (D65)", pixels_per_mm=resolution / size_mm,
                         provenance=prov, overwrite=overwrite)
    kwargs = {"material": mat, "resolution": int(resolution), "spp": int(spp), "max_depth": int(max_depth),
              "lamp": lamp, "mesh_texels_per_mm": float(mesh_texels_per_mm)}
    t0 = time.perf_counter()
    if workers and workers > 0:
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:  # any free port
            futs = [client.submit(_render_view, str(stack.path), v, kwargs, vd[v], ld, seed, pure=False)
                    for v in range(len(vd))]
            client.gather(futs)
    else:
        for v in range(len(vd)):
            _render_view(str(stack.path), v, kwargs, vd[v], ld, seed)
    dt = time.perf_counter() - t0
    finalize_stack(stack, render_seconds=dt, shots=len(vd) * len(ld))
    log.info("ground truth %s: %d x %d shots at %d^2 in %.1f s", dest, len(vd), len(ld), resolution, dt)
    return Path(dest)
