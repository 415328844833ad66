"""Meshes and textures of the simulated holder and its targets (sample-local frame, metres).

Pure numpy (no Mitsuba): PLY files for the plate (a square frame around the opening, with
the marker texture's uv), the opening's walls, heightfield samples, and the bitmaps of
the plate (grey + ArUco markers) and the chessboard, and the rim standing around the plate.

Texture orientation (a known trap): Mitsuba looks a bitmap up with row 0 at
``v = 0``. Our meshes set ``v = (top - y) / extent``, so image row 0 is the *top*
(+y) edge, as in :func:`btfrig.holder.marker_image`; the frontal view shows markers upright.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from btfrig.errors import ConfigError
from btfrig.holder import DEFAULT_HOLDER, HolderLayout, Rim, chessboard_corners, marker_image

__all__ = ["write_ply", "vertex_normals", "plate_mesh", "wall_mesh", "square_mesh", "grid_mesh", "plate_bitmap",
           "chessboard_bitmap", "rim_mesh", "MARKER_WHITE", "MARKER_BLACK", "WALL_DEPTH"]

#: Reflectances of the printed marker's white and black (diffuse, spectrally flat).
MARKER_WHITE = 0.90
MARKER_BLACK = 0.03
#: Depth of the opening's walls below the reference plane, metres (deeper than any relief).
WALL_DEPTH = 0.012


def write_ply(path, vertices, faces, uv=None, normals=None) -> Path:
    """Write a binary little-endian PLY (float32 x y z [nx ny nz] [u v], int32 triangles).

    With ``normals`` Mitsuba uses them as they are; without, a mesh loaded with vertex
    normals gets them computed by Mitsuba with parallel atomic adds, whose float order
    (and so the last bits) changes from load to load (see :func:`vertex_normals`).
    """
    v = np.asarray(vertices, np.float32).reshape(-1, 3)
    f = np.asarray(faces, np.int32).reshape(-1, 3)
    cols = [v]
    props = ["x", "y", "z"]
    if normals is not None:
        cols.append(np.asarray(normals, np.float32).reshape(-1, 3))
        props += ["nx", "ny", "nz"]
    if uv is not None:
        cols.append(np.asarray(uv, np.float32).reshape(-1, 2))
        props += ["u", "v"]
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}"]
    head += [f"property float {p}" for p in props]
    head += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header", ""]
    vert = np.ascontiguousarray(np.concatenate(cols, axis=1), "<f4")
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    path = Path(path)
    with open(path, "wb") as fh:
        fh.write("\n".join(head).encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())
    return path


def vertex_normals(vertices, faces) -> np.ndarray:
    """Angle-weighted vertex normals (V, 3) float64, summed in a fixed order.

    Mitsuba's own scheme (each face's unit normal weighted by its corner angle at the
    vertex), but computed here in float64 with sequential sums, so the same mesh always
    gets the same normals. Mitsuba computes them at load time with parallel atomic
    scatter-adds whose order depends on thread scheduling: the normals then differ in the
    last bits from one process to the next, and so do the renders (measured: the corduroy
    sample's 160 801 normals hashed differently in each of 3 processes). A vertex no face
    uses, or whose faces are degenerate, gets +z.
    """
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    p = v[f]  # (F, corner, xyz)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    n[~ok] = 0.0
    acc = np.zeros_like(v)
    for j in range(3):
        a, b = p[:, (j + 1) % 3] - p[:, j], p[:, (j + 2) % 3] - p[:, j]
        angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
        for k in range(3):  # bincount sums in index order: deterministic
            acc[:, k] += np.bincount(f[:, j], weights=n[:, k] * angle, minlength=len(v))
    length = np.linalg.norm(acc, axis=1)
    ok = length > 0
    acc[ok] /= length[ok, None]
    acc[~ok] = (0.0, 0.0, 1.0)
    return acc


def _quads(n_rows, n_cols, offset=0):
    """Two counter-clockwise (seen from +z, rows top to bottom) triangles per grid cell."""
    idx = np.arange(n_rows * n_cols).reshape(n_rows, n_cols) + offset
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()  # top-left, top-right
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()  # bottom-right, bottom-left
    return np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])


def grid_mesh(x, y, z):
    """Triangles of a heightfield ``z[i, j]`` at ``(x[j], y[i])`` (y descending), normals +z."""
    X, Y = np.meshgrid(x, y)
    v = np.stack([X.ravel(), Y.ravel(), np.asarray(z).ravel()], axis=1)
    ext = (x[-1] - x[0])
    uv = np.stack([(X.ravel() - x[0]) / ext, (y[0] - Y.ravel()) / ext], axis=1)
    return v, _quads(len(y), len(x)), uv


def square_mesh(half: float, z: float = 0.0, centre=(0.0, 0.0)):
    """A square facing +z (two triangles), uv row 0 at its top edge."""
    return grid_mesh(np.array([-half, half]) + centre[0], np.array([half, -half]) + centre[1],
                     np.full((2, 2), z))


def plate_mesh(layout: HolderLayout = DEFAULT_HOLDER):
    """The plate's top face: a square frame around the opening; uv spans the whole plate."""
    P, s = layout.plate_size / 2, layout.opening_size / 2
    t = np.array([-P, -s, s, P])
    X, Y = np.meshgrid(t, t[::-1])
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(16)], axis=1)
    uv = np.stack([(X.ravel() + P) / (2 * P), (P - Y.ravel()) / (2 * P)], axis=1)
    f = _quads(4, 4)
    keep = np.ones(9, bool)
    keep[4] = False  # the centre cell is the opening
    f = f.reshape(2, 9, 3)[:, keep].reshape(-1, 3)
    return v, f, uv


def wall_mesh(layout: HolderLayout = DEFAULT_HOLDER, depth: float = WALL_DEPTH):
    """The opening's four walls, from z=0 down to ``-depth``, facing the opening's centre."""
    c = layout.opening_corners()  # TL, TR, BR, BL at z = 0
    verts, faces = [], []
    for k in range(4):
        p, q = c[k], c[(k + 1) % 4]
        base = len(verts)
        verts += [p, q, q - [0, 0, depth], p - [0, 0, depth]]
        # Corners run clockwise seen from +z, so (p, q, q_low) would face outward: reversed.
        faces += [[base, base + 2, base + 1], [base, base + 3, base + 2]]
    return np.array(verts), np.array(faces), None


def _quad(a, b, c, d, normal):
    """Two triangles of the quad a-b-c-d (vertices in order round it), wound to face ``normal``."""
    a, b, c, d = (np.asarray(p, np.float64) for p in (a, b, c, d))
    if np.dot(np.cross(b - a, c - a), normal) < 0:
        a, b, c, d = a, d, c, b
    return [a, b, c, d]


def rim_mesh(rim: Rim):
    """The holder's rim (:class:`btfrig.holder.Rim`): a square wall standing on the plate plane (z = 0 to
    its height), its inner face at ``+-half_size`` (m), ``thickness`` thick; inner, top and outer faces.

    The rig's kinematics plans with the same wall (``rig.holder``:
    :func:`btfrig.rig.kinematics.hidden_fraction`); here it is drawn, so that it hides the plate near it
    at grazing views and shadows it under grazing light, as a real rim does.
    """
    s, o, h = float(rim.half_size), float(rim.half_size) + float(rim.thickness), float(rim.height)
    quads = []
    for k in range(4):  # the sides at +x, +y, -x, -y: rotate the +x side's faces by k quarter turns
        c, sn = (1.0, 0.0, -1.0, 0.0)[k], (0.0, 1.0, 0.0, -1.0)[k]

        def rot(x, y, z):
            return (c * x - sn * y, sn * x + c * y, z)

        def n(x, y, z):
            return np.array(rot(x, y, z))

        quads.append(_quad(rot(s, -s, 0), rot(s, s, 0), rot(s, s, h), rot(s, -s, h), n(-1, 0, 0)))  # inner face
        quads.append(_quad(rot(o, -o, 0), rot(o, o, 0), rot(o, o, h), rot(o, -o, h), n(1, 0, 0)))  # outer face
        quads.append(_quad(rot(s, -s, h), rot(s, s, h), rot(o, o, h), rot(o, -o, h), n(0, 0, 1)))  # top
    verts = np.array([p for q in quads for p in q])
    faces = np.array([[4 * i, 4 * i + 1, 4 * i + 2] for i in range(len(quads))]
                     + [[4 * i, 4 * i + 2, 4 * i + 3] for i in range(len(quads))])
    return verts, faces, None


def plate_bitmap(*, texels_per_mm: float, layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """Reflectance image of the plate's top face, float32 (H, W), row 0 at +y.

    Grey plate, white quiet zones, black ArUco modules (ids = marker index). The texel
    size divides the marker geometry exactly (marker edges fall on texel edges, every quiet
    zone starts on a texel edge), so a nearest-neighbour lookup draws sharp edges at their
    true positions; a holder where it does not is a :class:`ConfigError`.
    """
    tpm = float(texels_per_mm)
    n = int(round(layout.plate_size * 1e3 * tpm))
    img = np.full((n, n), layout.plate_reflectance, np.float32)
    zone = layout.marker_size + 2 * layout.marker_margin
    zpx = int(round(zone * 1e3 * tpm))
    module_mm = layout.marker_size * 1e3 / layout.marker_modules
    per_module = module_mm * tpm
    if abs(zpx - zone * 1e3 * tpm) > 1e-6 or abs(per_module - round(per_module)) > 1e-6:
        raise ConfigError(f"sim.render.plate_texels_per_mm: {tpm} does not divide the marker modules exactly "
                          f"({layout.marker_modules} modules of {module_mm:g} mm, "
                          f"quiet zone {zone * 1e3:g} mm)")
    for i, (cx, cy) in enumerate(layout.marker_centres):
        m = marker_image(i, zpx, layout=layout).astype(np.float32) / 255.0
        m = MARKER_BLACK + (MARKER_WHITE - MARKER_BLACK) * m
        col = (cx - zone / 2 + layout.plate_size / 2) * 1e3 * tpm
        row = (layout.plate_size / 2 - cy - zone / 2) * 1e3 * tpm
        if abs(col - round(col)) > 1e-6 or abs(row - round(row)) > 1e-6:
            raise ConfigError(f"sim.render.plate_texels_per_mm: marker {i}'s quiet zone does not start on a texel "
                              f"edge at {tpm} texels/mm (move the marker or change the texel size)")
        row0, col0 = int(round(row)), int(round(col))
        img[row0:row0 + zpx, col0:col0 + zpx] = m
    return img


def chessboard_bitmap(*, texels_per_square: int = 8, layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """Reflectance image (H, W) float32 of the opening with the chessboard, row 0 at +y.

    The board (``board_squares`` squares of ``board_square``) is centred in the opening on
    a white surround; the top-left square is black (see :func:`btfrig.holder.chessboard_corners`).
    """
    n, sq = layout.board_squares, layout.board_square
    px_per_m = texels_per_square / sq
    size = int(round(layout.opening_size * px_per_m))
    img = np.full((size, size), MARKER_WHITE, np.float32)
    o = (size - n * texels_per_square) // 2
    if abs((layout.opening_size - n * sq) * px_per_m / 2 - o) > 1e-6:
        raise ValueError("chessboard_bitmap: the board does not sit on whole texels in the opening")
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    board = np.where((ii + jj) % 2 == 0, MARKER_BLACK, MARKER_WHITE).astype(np.float32)
    img[o:o + n * texels_per_square, o:o + n * texels_per_square] = np.kron(
        board, np.ones((texels_per_square, texels_per_square), np.float32))
    assert chessboard_corners(layout).shape[0] == (n - 1) ** 2
    return img
