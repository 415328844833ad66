"""Preview scenes for a material: a flat sample, a sphere, a draped cloth, under a lamp or an environment map.

World frame: z up, the object centred on the origin, the camera 30 deg above the horizon looking
at it from -y (so a flat sample shows its +v edge at the top of the image). Lengths are
unitless (the object is about 2 wide). Every scene description is a plain dict for
``mi.load_dict``; :func:`scene_dict` assembles one, with the material given as a BSDF dict (the
``btfrig`` plugin, or Mitsuba's ``diffuse`` / ``roughconductor`` for comparisons).

The cloth is generated here, not shipped: a square of cloth (:func:`cloth_mesh`) draped over a
sphere, with radial folds where it hangs, as a triangle mesh with uv (u along +x, v along +y of
the flat square), vertex normals and an exact, deterministic geometry.
"""

from __future__ import annotations

import atexit
import math
import os
import shutil
import tempfile

import numpy as np

from btfrig.errors import ConfigError

__all__ = ["SCENES", "LIGHTS", "cloth_mesh", "scene_dict", "material_dict"]

SCENES = ("plane", "sphere", "cloth")
LIGHTS = ("lamp", "env")
#: Distance of the lamp from the origin; its radiance is set so that it gives an irradiance of pi
#: at the origin (a white Lambertian facing it reads 1).
_LAMP_DIST = 6.0
_LAMP_RADIUS = 0.3
_FLOOR_ALBEDO = 0.35
_PLY: dict = {}


def cloth_mesh(n: int = 96) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A draped cloth: ``(positions (n*n, 3) float64, faces (F, 3) uint32, uv (n*n, 2) float64)``.

    A 2.4 x 2.4 square (uv [0, 1]^2 over it) lies over a sphere of radius 0.6 whose top is 0.7 above
    the floor (z = 0); outside the sphere's support the cloth falls towards the floor with eight
    folds whose amplitude grows with the distance from the top. ``n`` vertices per side.
    """
    if n < 4:
        raise ConfigError(f"cloth mesh: n must be >= 4 (got {n})")
    s = np.linspace(-1.2, 1.2, n)
    x, y = np.meshgrid(s, s)  # row index j along +y, column i along +x
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)
    top, radius = 0.7, 0.6
    cap = top - radius + np.sqrt(np.clip(radius ** 2 - r ** 2, 0, None))  # over the sphere
    fall = np.exp(-((np.maximum(r - 0.35, 0)) / 0.55) ** 2)  # hanging part, smooth to the floor
    z = np.maximum(cap, (top - 0.05) * fall) + 0.02
    folds = 0.09 * np.clip(r - 0.4, 0, None) * np.cos(8 * phi + 1.5 * r)
    # folds push the cloth sideways (radially) and up/down; the uv stays that of the flat square
    px = x + folds * np.cos(phi) * 0.5
    py = y + folds * np.sin(phi) * 0.5
    pz = z + folds
    pos = np.stack([px, py, pz], axis=-1).reshape(-1, 3)
    uv = np.stack([(x + 1.2) / 2.4, (y + 1.2) / 2.4], axis=-1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1))
    a = (j * n + i).ravel()
    b, c, d = a + 1, a + n, a + n + 1
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)
    return pos, faces, uv


def _cloth_ply(mi, n: int = 96) -> str:
    """The cloth written once per process as a PLY in a private temporary directory (removed at exit).

    A ``mi.Mesh`` built in Python cannot take a BSDF afterwards; a ``ply`` shape can.
    """
    if n in _PLY:
        return _PLY[n]
    pos, faces, uv = cloth_mesh(n)
    mesh = mi.Mesh("cloth", len(pos), len(faces), has_vertex_normals=True, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(pos.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.ravel())
    params["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    params.update()
    mesh.recompute_vertex_normals()
    tmp = tempfile.mkdtemp(prefix="btfrig-cloth-")
    atexit.register(shutil.rmtree, tmp, True)
    path = os.path.join(tmp, f"cloth-{n}.ply")
    mesh.write_ply(path)
    _PLY[n] = path
    return path


def material_dict(kind: str, *, filename=None, uv_scale: float = 1.0, interp: str = "nearest4") -> dict:
    """A BSDF dict: ``"btfrig"`` (needs ``filename``), ``"diffuse"`` or ``"roughconductor"`` (benchmarks)."""
    if kind == "btfrig":
        if filename is None:
            raise ConfigError("material 'btfrig' needs a BTF filename")
        return {"type": "btfrig", "filename": str(filename), "uv_scale": float(uv_scale), "interp": interp}
    if kind == "diffuse":
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}
    if kind == "roughconductor":
        return {"type": "roughconductor", "material": "Au", "alpha": 0.2}
    raise ConfigError(f"material: must be 'btfrig', 'diffuse' or 'roughconductor', not {kind!r}")


def scene_dict(mi, bsdf: dict, *, scene: str = "sphere", light: str = "lamp", envmap=None,
               resolution: int = 512, spp: int = 64, max_depth: int = 4) -> dict:
    """The ``mi.load_dict`` description of preview ``scene`` with material ``bsdf``.

    Parameters
    ----------
    mi : module
        ``mitsuba`` with a variant set.
    bsdf : dict
        The material (:func:`material_dict`).
    scene : {"plane", "sphere", "cloth"}
    light : {"lamp", "env"}
        A small spherical lamp above-left of the camera plus a dim uniform sky, or the
        environment map ``envmap`` (a lat-long ``.exr``, z up).
    resolution : int
        Image width and height in pixels.
    spp : int
        Samples per pixel.
    """
    if scene not in SCENES:
        raise ConfigError(f"scene: must be one of {SCENES}, not {scene!r}")
    if light not in LIGHTS:
        raise ConfigError(f"light: must be one of {LIGHTS}, not {light!r}")
    T = mi.ScalarTransform4f
    elev = math.radians(30 if scene != "plane" else 45)
    dist = 5.0
    eye = [0.0, -dist * math.cos(elev), dist * math.sin(elev) + (0.35 if scene == "cloth" else 0)]
    target = [0.0, 0.0, 0.35 if scene == "cloth" else 0.0]
    d: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(max_depth)},
        "sensor": {"type": "perspective", "fov": 34 if scene != "plane" else 30,
                   "to_world": T().look_at(origin=eye, target=target, up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": int(resolution), "height": int(resolution),
                            "pixel_format": "rgb", "rfilter": {"type": "gaussian"}},
                   "sampler": {"type": "independent", "sample_count": int(spp)}},
    }
    if scene == "plane":
        d["object"] = {"type": "rectangle", "bsdf": bsdf}
    elif scene == "sphere":
        # turned so that the texture's seam (u = 0, Mitsuba's +x) faces away from the camera
        d["object"] = {"type": "sphere", "to_world": T().rotate([0, 0, 1], 90), "bsdf": bsdf}
    else:
        d["object"] = {"type": "ply", "filename": _cloth_ply(mi), "face_normals": False,
                       "bsdf": {"type": "twosided", "material": bsdf}}
    if scene != "plane":
        z0 = -1.0 if scene == "sphere" else 0.0
        d["floor"] = {"type": "rectangle", "to_world": T().translate([0, 0, z0]).scale(6.0),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": _FLOOR_ALBEDO}}}
    if light == "lamp":
        pos = np.array([-0.55, -0.45, 0.70])
        pos = pos / np.linalg.norm(pos) * _LAMP_DIST
        d["lamp"] = {"type": "sphere", "radius": _LAMP_RADIUS, "center": pos.tolist(),
                     "emitter": {"type": "area", "radiance": {"type": "rgb",
                                                              "value": (_LAMP_DIST / _LAMP_RADIUS) ** 2}}}
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.08}}
    else:
        if envmap is None:
            raise ConfigError("--light env needs an environment map (FILE.exr)")
        d["sky"] = {"type": "envmap", "filename": str(envmap),
                    "to_world": T().rotate([1, 0, 0], 90)}  # lat-long maps are y up; the scene is z up
    return d
