"""The normtexture stack on disk: a chunked zarr v3 group (see docs/architecture.md).

Written shot by shot (one chunk per shot, so Dask workers can write concurrently
without locks) by postprocessing and by the simulator's ground truth; read slot by
slot by the codecs without loading the whole stack.

Reading verifies what it reads: every chunk carries zarr's own CRC-32C (a damaged or
truncated chunk is a :class:`~btfrig.errors.FileFormatError` naming the shot, not a
traceback), and a chunk missing from a shot marked ok is an error naming the shot instead
of zeros. A stack that is not ``complete`` (its writer was interrupted) is refused by
:func:`open_stack` unless the caller says otherwise. Arrays carry ``dimension_names``, so
``xarray.open_zarr(path, consolidated=False)`` opens a stack as well as plain zarr.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec
from zarr.errors import ZarrUserWarning

from btfrig.errors import BtfrigError, FileFormatError, MissingInputError, OutputExistsError

if TYPE_CHECKING:
    from zarr.core.array_spec import ArrayConfigParams

__all__ = ["FORMAT", "create_stack", "open_stack", "NormtextureStack", "finalize_stack", "is_finished_stack",
           "check_stack_output", "stack_nbytes"]

FORMAT = "btfrig-normtextures"
VERSION = 4  # 2: CRC-32C on every chunk, dimension_names, empty chunks are stored; 3: the ``missing`` table;
#             4: the per-texel ``noise`` array (a stack created without one stays version 3)
#: the version of a stack without the ``noise`` array (and of an older stack given its ``missing`` table)
VERSION_WITHOUT_NOISE = 3
COLOUR_SPACES = ("linear sRGB (D65)", "CIE XYZ")
ARRAYS = ("normtex", "valid", "shot_ok", "view_dir", "light_dir", "nominal_view_dir", "nominal_light_dir")
#: arrays added by a format version (older stacks lack them; readers compute what they hold)
ARRAYS_SINCE = {"missing": 3, "noise": 4}
#: xarray's names for each array's axes
DIMS = {"normtex": ("view", "light", "y", "x", "channel"), "noise": ("view", "light", "y", "x", "channel"),
        "valid": ("view", "light", "y", "x"),
        "shot_ok": ("view", "light"), "missing": ("view", "light"), "view_dir": ("view", "light", "xyz"), "light_dir": ("view", "light", "xyz"),
        "nominal_view_dir": ("view", "xyz"), "nominal_light_dir": ("light", "xyz")}
DTYPES = {"normtex": ("float16", "float32"), "noise": ("float16",), "valid": ("bool",), "shot_ok": ("bool",), "missing": ("bool",),
          "view_dir": ("float64",), "light_dir": ("float64",), "nominal_view_dir": ("float64",),
          "nominal_light_dir": ("float64",)}
# an all-zero shot is stored, so a missing chunk means damage
_CONFIG: ArrayConfigParams = {"write_empty_chunks": True}
# Also process-wide: writers that index ``stack.group[name]`` directly (tests, helpers, Dask workers,
# which import this module to open a stack) must store chunks equal to the fill value too, or a
# later reader would take a shot of zeros (or an all-False shot_ok) for a deleted chunk. btfrig
# keeps no other zarr data.
zarr.config.set({"array.write_empty_chunks": True})
_SMALL = ("shot_ok", "view_dir", "light_dir", "nominal_view_dir", "nominal_light_dir")


_CHAIN = [("bytes", "little"), ("zstd", None), ("crc32c", None)]


def _codec_chain(a) -> list:
    try:
        d = a.metadata.to_dict()["codecs"]
        return [(c["name"], (c.get("configuration") or {}).get("endian")) for c in d]
    except Exception:  # noqa: BLE001 - damaged metadata
        return []


def _codecs() -> dict:
    return {"compressors": (ZstdCodec(level=0), Crc32cCodec()), "config": _CONFIG}


@dataclass
class NormtextureStack:
    """A handle on a normtexture stack. Arrays are zarr arrays (lazy); index them to read.

    Attributes
    ----------
    path : Path
    normtex : zarr.Array  (V, L, H, W, 3) float16 or float32, reflectance factor
    valid : zarr.Array    (V, L, H, W) bool
    shot_ok : zarr.Array  (V, L) bool
    missing : zarr.Array  (V, L) bool, slots with no valid data (format 3; :meth:`missing_mask` for any stack)
    view_dir, light_dir : zarr.Array (V, L, 3) float64, actual sample-local directions
    nominal_view_dir : ndarray (V, 3); nominal_light_dir : ndarray (L, 3)
    attrs : dict

    :meth:`view_slot` and :meth:`valid_slot` are the verified reads (what the codecs use).
    """

    path: Path
    group: zarr.Group

    def _arr(self, name):
        """Array ``name`` of the group, opened once per handle (a group lookup costs milliseconds)."""
        cache = self.__dict__.setdefault("_arrays", {})
        if name not in cache:
            arr = self.group[name]
            if not isinstance(arr, zarr.Array):
                raise FileFormatError(f"{self.path}: {name} is not an array")
            cache[name] = arr.with_config(_CONFIG)
        return cache[name]

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        if name in ("normtex", "valid", "shot_ok", "view_dir", "light_dir", "missing", "noise"):
            return self._arr(name)
        if name in ("nominal_view_dir", "nominal_light_dir"):
            return self._read(name, Ellipsis, "its nominal directions")
        raise AttributeError(name)

    @property
    def attrs(self) -> dict:
        return dict(self.group.attrs)

    @property
    def shape(self) -> tuple:
        return tuple(self._arr("normtex").shape)

    def describe_shot(self, v: int, l: int) -> str:
        """``shot (view slot v, light slot l; view theta/phi .., light theta/phi ..)`` for messages."""
        try:
            from btfrig.frames import angles_from_dir

            nv = self.__dict__.get("_nominal") or (self._arr("nominal_view_dir")[...],
                                                    self._arr("nominal_light_dir")[...])
            tv, pv = np.rad2deg(angles_from_dir(nv[0][v]))
            tl, pl = np.rad2deg(angles_from_dir(nv[1][l]))
            dirs = f"; view theta {tv:.1f} phi {pv:.1f} deg, light theta {tl:.1f} phi {pl:.1f} deg"
        except Exception:  # noqa: BLE001 - the directions may be what is damaged
            dirs = ""
        return f"shot (view slot {v}, light slot {l}{dirs})"

    def _read(self, name, index, what):
        try:
            return np.asarray(self._arr(name)[index])
        except BtfrigError:
            raise
        except Exception as exc:  # noqa: BLE001 - zarr and its codecs raise many types for damage
            raise FileFormatError(f"{self.path}: {what}: array {name!r} is damaged "
                                  f"({type(exc).__name__}: {str(exc)[:120]}); rerun the command that wrote it") from None

    def chunk_file(self, name: str, coords) -> Path:
        """The file of chunk ``coords`` (chunk-grid indices) of array ``name``."""
        try:
            key = self._arr(name).metadata.encode_chunk_key(tuple(int(c) for c in coords))
        except Exception as exc:  # noqa: BLE001 - damaged metadata
            raise FileFormatError(f"{self.path}: array {name!r} has a damaged chunk key encoding ({exc})") from None
        return self.path / name / key

    @property
    def has_noise(self) -> bool:
        """Whether the stack carries the per-texel ``noise`` array (format 4): sigma of every texel of
        ``normtex`` in its units (reflectance factor), float16 (V, L, H, W, 3); NaN where no estimate was
        written, 0 where the texel is invalid."""
        arrays = self.__dict__.get("_arrays", {})
        if "noise" in arrays:
            return True
        try:
            self._arr("noise")
            return True
        except KeyError:
            return False

    def shot_ok_mask(self) -> np.ndarray:
        """``shot_ok`` (V, L) as a verified read (read once by a read-only handle)."""
        cached = self.__dict__.get("_shot_ok")
        if cached is not None:
            return cached.copy()
        ok = self._read("shot_ok", Ellipsis, "its shot_ok table")
        if ok.shape != self.shape[:2]:
            raise FileFormatError(f"{self.path}: shot_ok has shape {ok.shape}, expected {self.shape[:2]}")
        return ok.astype(bool)

    def has_missing_table(self) -> bool:
        """Whether the stack stores the ``missing`` table (format 3 and later)."""
        try:
            return "missing" in self.__dict__.get("_arrays", {}) or isinstance(self.group.get("missing"), zarr.Array)
        except Exception:  # noqa: BLE001 - a damaged child is found by open_stack
            return False

    def compute_missing(self) -> np.ndarray:
        """Slots (V, L) with no valid data, from the tables: a shot not ok, or one without any valid texel.

        Reads every validity mask (one read per view slot); :meth:`missing_mask` reads the stored table.
        """
        ok = self.shot_ok_mask()
        missing = ~ok
        for v in range(self.shape[0]):
            if ok[v].any():
                any_valid = np.asarray(self._read("valid", v, f"view slot {v}"), bool).any(axis=(1, 2))
                missing[v] |= ~any_valid
        return missing

    def missing_mask(self) -> np.ndarray:
        """The missing slots (V, L) bool: True where the stack holds no valid data for the shot.

        A flagged shot (stored as zeros), a shot the run never took and a shot whose validity mask
        is all False are missing; codecs fill them from measured neighbours instead of encoding zeros
        (docs/missing-slots.md). A complete stack of format 3 stores the table (written by
        :func:`finalize_stack`); for older or incomplete stacks it is computed (:meth:`compute_missing`).
        """
        cached = self.__dict__.get("_missing")
        if cached is not None:
            return cached.copy()
        if self.attrs.get("complete") is True and self.has_missing_table():
            m = self._read("missing", Ellipsis, "its missing-slot table").astype(bool)
            if m.shape != self.shape[:2]:
                raise FileFormatError(f"{self.path}: missing has shape {m.shape}, expected {self.shape[:2]}")
            if np.any(m < ~self.shot_ok_mask()):
                raise FileFormatError(f"{self.path}: the missing table marks a shot that is not ok as measured; "
                                      f"the stack is damaged: rerun btfrig postprocess")
        else:
            m = self.compute_missing()
        if "_shot_ok" in self.__dict__:  # a read-only handle: the tables do not change under it
            self.__dict__["_missing"] = m
        return m.copy()

    def _check_present(self, name, v, ok=None):
        ok = self.shot_ok_mask()[v] if ok is None else ok
        nd = len(self._arr(name).shape)
        for l in np.flatnonzero(ok):
            f = self.chunk_file(name, (v, l) + (0,) * (nd - 2))
            if not f.exists():
                raise FileFormatError(f"{self.path}: {self.describe_shot(v, int(l))} is marked ok but its "
                                      f"{name} chunk ({f.relative_to(self.path)}) is missing; the stack is "
                                      f"damaged: rerun btfrig postprocess")

    def _slot(self, name, v, dtype):
        v = int(v)
        if not 0 <= v < self.shape[0]:
            raise IndexError(f"{self.path}: view slot {v} out of range (0..{self.shape[0] - 1})")
        self._check_present(name, v)
        try:
            return np.asarray(self._arr(name)[v], dtype=dtype)
        except Exception as exc:  # noqa: BLE001 - find the damaged shot and name it
            for l in range(self.shape[1]):
                self._read(name, (v, l), self.describe_shot(v, l))
            raise FileFormatError(f"{self.path}: view slot {v}: array {name!r} is damaged "
                                  f"({type(exc).__name__}: {str(exc)[:120]})") from None

    def view_slot(self, v: int) -> np.ndarray:
        """All light images of view slot ``v`` as float32 (L, H, W, 3), verified (see the module)."""
        return self._slot("normtex", v, np.float32)

    def valid_slot(self, v: int) -> np.ndarray:
        """The validity masks of view slot ``v`` (L, H, W) bool, verified like :meth:`view_slot`."""
        return self._slot("valid", v, bool)

    def verify_small_arrays(self) -> None:
        """Read every chunk of the per-shot tables and direction arrays (a complete stack has them all)."""
        for name in _SMALL + (("missing",) if self.has_missing_table() else ()):
            a = self._arr(name)
            if len(a.chunks) != len(a.shape) or min(a.chunks, default=1) < 1:
                raise FileFormatError(f"{self.path}: array {name!r} has chunks {a.chunks} for shape {a.shape}")
            grid = [range(math.ceil(s / c)) for s, c in zip(a.shape, a.chunks)]
            for coords in itertools.product(*grid):
                if not self.chunk_file(name, coords).exists():
                    raise FileFormatError(f"{self.path}: array {name!r} chunk {coords} is missing; the stack "
                                          f"is damaged: rerun btfrig postprocess")
            x = self._read(name, Ellipsis, "its tables")
            if x.dtype.kind == "f" and not np.all(np.isfinite(x)):
                raise FileFormatError(f"{self.path}: array {name!r} has NaN/Inf directions")

    def write_shot_chunks(self, v: int, l: int | slice, texture, valid=None, noise=None) -> None:
        """Write the chunks that belong to shot (v, l) alone: its normtexture and its validity mask.

        The one chunk writer of the stack: postprocessing's workers, the batch's shot tasks,
        :meth:`write_shot` and the test stacks of :mod:`btfrig.testing.woven` all store shots
        through it. ``shot_ok`` and the direction arrays span many shots per chunk, so concurrent
        writers leave them to the one process that owns the whole stack (it writes them once at
        the end), and there is no read-modify-write of a shared chunk.

        Parameters
        ----------
        v : int
            View slot.
        l : int or slice
            Light slot, or a slice of them (``slice(None)``: the whole view slot in one call, one
            chunk per shot all the same).
        texture : array (H, W, 3), or (n, H, W, 3) for a slice
            Reflectance factors, any float dtype; stored in the stack's dtype.
        valid : array (H, W) bool (or (n, H, W)), optional
            Default: every texel valid.
        noise : array like ``texture``, optional
            The per-texel sigma (a stack created with ``noise=True``); stored as float16 (clipped to its range).

        Raises
        ------
        ValueError
            ``texture`` has a NaN or infinite texel (nothing is written), or ``noise`` is given to a
            stack without the array.
        """
        texture = np.asarray(texture)
        if not np.all(np.isfinite(texture)):
            raise ValueError(f"{self.path}: shot (view {v}, light {l}) has NaN/Inf texels")
        self.normtex[v, l] = texture.astype(self.normtex.dtype)
        self.valid[v, l] = np.ones(texture.shape[:-1], bool) if valid is None else np.asarray(valid, bool)
        if noise is not None:
            if not self.has_noise:
                raise ValueError(f"{self.path}: the stack has no noise array (create it with noise=True)")
            n = np.clip(np.nan_to_num(np.asarray(noise, np.float32), nan=np.inf), 0, 65504.0)
            self.noise[v, l] = n.astype(np.float16)

    def write_shot(self, v: int, l: int, texture, valid=None, *, view_dir=None, light_dir=None,
                   ok: bool = True, noise=None) -> None:
        """Write one shot's normtexture (H, W, 3), its validity mask, its noise (optional) and its actual directions.

        For a single writer (the simulator's ground truth, tests): the shot's chunks go through
        :meth:`write_shot_chunks`, then its entries of the shared tables are set.
        """
        self.write_shot_chunks(v, l, texture, valid, noise)
        if view_dir is not None:
            self.view_dir[v, l] = view_dir
        if light_dir is not None:
            self.light_dir[v, l] = light_dir
        self.shot_ok[v, l] = ok


def stack_nbytes(n_views: int, n_lights: int, resolution, dtype="float32") -> int:
    """Uncompressed size of a stack (texels, masks, tables): what its writer must have free."""
    h, w = (resolution, resolution) if np.isscalar(resolution) else tuple(resolution)
    per_shot = h * w * (3 * np.dtype(dtype).itemsize + 1) + 2 * 3 * 8 + 1
    return int(n_views * n_lights * per_shot + (n_views + n_lights) * 3 * 8)


def _group_attrs(path: Path) -> dict | None:
    try:
        meta = json.loads((path / "zarr.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("node_type") != "group":
        return None
    attrs = meta.get("attributes")
    return attrs if isinstance(attrs, dict) else None


def is_finished_stack(path) -> bool:
    """Whether ``path`` is a directory holding a complete btfrig normtexture stack (by its attrs)."""
    path = Path(path)
    attrs = _group_attrs(path) if path.is_dir() and not path.is_symlink() else None
    return attrs is not None and attrs.get("format") == FORMAT and attrs.get("complete") is True


def check_stack_output(path) -> bool:
    """May a stack be written to ``path``? False: nothing there; True: a finished stack to replace.

    Raises
    ------
    OutputExistsError
        ``path`` exists and is not a finished normtexture stack (a file, a run directory, any other
        directory, an incomplete stack): it is never touched.
    """
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        return False
    if is_finished_stack(path):
        return True
    if path.is_dir() and not path.is_symlink():
        attrs = _group_attrs(path) or {}
        if attrs.get("format") == FORMAT:
            raise OutputExistsError(f"{path}: an incomplete normtexture stack (an interrupted write?) is there; "
                                    f"refusing to replace it: remove it yourself or choose another output path")
        raise OutputExistsError(f"{path}: exists and is not a btfrig normtexture stack; refusing to touch it: "
                                f"choose another output path")
    raise OutputExistsError(f"{path}: exists and is a file, not a normtexture stack; refusing to touch it: "
                            f"choose another output path")


def create_stack(path, *, nominal_view_dir, nominal_light_dir, resolution: int | tuple,
                 dtype="float32", colour_space: str = "linear sRGB (D65)", pixels_per_mm: float,
                 provenance: dict | None = None, overwrite: bool = False, noise: bool = False) -> NormtextureStack:
    """Create an empty stack. Directions are sample-local unit vectors (V, 3) and (L, 3).

    ``noise``: also the per-texel ``noise`` array (sigma, float16, chunked like ``normtex``; format 4).

    ``resolution`` is the texture side in texels (or ``(H, W)``). Shots start as not
    ok and directions start as the nominal ones, so an unwritten shot is never mistaken
    for a measured one.
    """
    path = Path(path)
    if colour_space not in COLOUR_SPACES:
        raise ValueError(f"{path}: colour_space must be one of {COLOUR_SPACES}, not {colour_space!r}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float16, np.float32):
        raise ValueError(f"{path}: dtype must be float16 or float32, not {dtype}")
    vd = np.asarray(nominal_view_dir, np.float64).reshape(-1, 3)
    ld = np.asarray(nominal_light_dir, np.float64).reshape(-1, 3)
    h, w = np.broadcast_to(np.asarray(resolution), (2,)).tolist()  # one side for both, or (h, w)
    V, L = len(vd), len(ld)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise OutputExistsError(f"{path}: exists (refusing to overwrite a stack)")
        check_stack_output(path)  # only a finished stack may be replaced
        shutil.rmtree(path)
    g = zarr.open_group(str(path), mode="w-")
    c = _codecs()
    g.create_array("normtex", shape=(V, L, h, w, 3), chunks=(1, 1, h, w, 3), dtype=dtype, fill_value=0,
                   dimension_names=DIMS["normtex"], **c)
    g.create_array("valid", shape=(V, L, h, w), chunks=(1, 1, h, w), dtype=bool, fill_value=False,
                   dimension_names=DIMS["valid"], **c)
    if noise:
        g.create_array("noise", shape=(V, L, h, w, 3), chunks=(1, 1, h, w, 3), dtype=np.float16,
                       fill_value=float("nan"), dimension_names=DIMS["noise"], **c)
    shot_ok = g.create_array("shot_ok", shape=(V, L), chunks=(V, L), dtype=bool, fill_value=False,
                             dimension_names=DIMS["shot_ok"], **c)
    dirs = {name: g.create_array(name, shape=(V, L, 3), chunks=(1, L, 3), dtype=np.float64,
                                 dimension_names=DIMS[name], **c) for name in ("view_dir", "light_dir")}
    dirs["view_dir"][...] = np.broadcast_to(vd[:, None, :], (V, L, 3))
    dirs["light_dir"][...] = np.broadcast_to(ld[None, :, :], (V, L, 3))
    shot_ok[...] = np.zeros((V, L), bool)
    _create_missing(g)
    g.create_array("nominal_view_dir", data=vd, dimension_names=DIMS["nominal_view_dir"], **c)
    g.create_array("nominal_light_dir", data=ld, dimension_names=DIMS["nominal_light_dir"], **c)
    g.attrs.update({
        "format": FORMAT, "version": VERSION if noise else VERSION_WITHOUT_NOISE, "colour_space": colour_space,
        "units": "reflectance factor", "pixels_per_mm": float(pixels_per_mm),
        "size_mm": [w / pixels_per_mm, h / pixels_per_mm],
        "provenance": json.loads(json.dumps(provenance or {})),
        "complete": False,
    })
    return NormtextureStack(path, g)


def _create_missing(g) -> zarr.Array:
    V, L = g["shot_ok"].shape
    a = g.create_array("missing", shape=(V, L), chunks=(V, L), dtype=bool, fill_value=False,
                       dimension_names=DIMS["missing"], **_codecs())
    a[...] = np.ones((V, L), bool)  # nothing is measured until finalize_stack says what is
    return a


def finalize_stack(stack: NormtextureStack, *, missing=None, **extra_attrs) -> None:
    """Mark a stack complete (readers may require it) and store summary attributes.

    Also writes the ``missing`` table (:meth:`NormtextureStack.compute_missing`: slots not ok or
    without a valid texel), after ``shot_ok`` and every shot's chunks are written, and records its
    count as the attribute ``n_missing_slots``. A stack created by an older btfrig gains the table
    (and format version 3). A writer that knows which shots have no valid texel passes
    ``missing`` (V, L) bool and saves the read of every mask; a shot not ok is missing regardless.
    """
    stack.__dict__.pop("_missing", None)
    if missing is None:
        missing = stack.compute_missing()
    else:
        missing = np.asarray(missing, bool) | ~stack.shot_ok_mask()
    if not stack.has_missing_table():
        _create_missing(stack.group)
        stack.__dict__.get("_arrays", {}).pop("missing", None)
        stack.group.attrs["version"] = VERSION_WITHOUT_NOISE
    stack.missing[...] = missing
    stack.group.attrs.update({**json.loads(json.dumps(extra_attrs)), "n_missing_slots": int(missing.sum()),
                              "complete": True})


def open_stack(path, *, mode: Literal["r", "r+"] = "r", require_complete: bool | None = None) -> NormtextureStack:
    """Open a stack, checking its format tag, array shapes and dtypes; errors name the path.

    Parameters
    ----------
    path : path-like
    mode : {"r", "r+"}
    require_complete : bool, optional
        Refuse a stack whose writer did not finish (default: True when reading, ``mode="r"``;
        writers that add chunks to their own partial stack open it with ``"r+"``).

    Raises
    ------
    FileNotFoundError
        Nothing at ``path``.
    FileFormatError
        Not a stack, a damaged one (a missing or unreadable table, a missing chunk of a shot
        marked ok), or an incomplete one when ``require_complete``.
    """
    path = Path(path)
    if require_complete is None:
        require_complete = mode == "r"
    if not path.exists():
        raise MissingInputError(f"{path}: no such normtexture stack")
    with warnings.catch_warnings():  # zarr warns about what it cannot parse; the checks below say it in one line
        warnings.simplefilter("ignore", ZarrUserWarning)
        return _open_stack(path, mode, require_complete)


def _open_stack(path: Path, mode: Literal["r", "r+"], require_complete: bool) -> NormtextureStack:
    try:
        g = zarr.open_group(str(path), mode=mode)
        attrs = dict(g.attrs)
    except Exception as exc:  # noqa: BLE001 - zarr raises several types for a damaged group
        raise FileFormatError(f"{path}: not a zarr group ({type(exc).__name__}: {str(exc)[:120]})") from None
    if attrs.get("format") != FORMAT:
        raise FileFormatError(f"{path}: not a btfrig normtexture stack (format={attrs.get('format')!r})")
    try:
        members = dict(g.members())  # one round trip for every child
    except Exception:  # noqa: BLE001 - a damaged child: find it below, by name
        members = {}
    arrays = {}
    for name in ARRAYS:
        try:
            a = members[name] if name in members else g[name]
        except KeyError:
            raise FileFormatError(f"{path}: missing array {name!r}") from None
        except Exception as exc:  # noqa: BLE001 - a damaged zarr.json of the array
            raise FileFormatError(f"{path}: array {name!r} has damaged metadata "
                                  f"({type(exc).__name__}: {str(exc)[:120]})") from None
        if not isinstance(a, zarr.Array):
            raise FileFormatError(f"{path}: {name!r} is not an array")
        if str(a.dtype) not in DTYPES[name]:
            raise FileFormatError(f"{path}: {name} has dtype {a.dtype}, expected {' or '.join(DTYPES[name])}")
        arrays[name] = a
    version = attrs.get("version", 1)
    for name, since in ARRAYS_SINCE.items():
        if name in members or (isinstance(version, int) and version >= since):
            try:
                a = members[name] if name in members else g[name]
            except KeyError:
                raise FileFormatError(f"{path}: missing array {name!r} (format version {version})") from None
            except Exception as exc:  # noqa: BLE001 - a damaged zarr.json of the array
                raise FileFormatError(f"{path}: array {name!r} has damaged metadata "
                                      f"({type(exc).__name__}: {str(exc)[:120]})") from None
            if not isinstance(a, zarr.Array) or str(a.dtype) not in DTYPES[name]:
                raise FileFormatError(f"{path}: {name!r} is not a {' or '.join(DTYPES[name])} array")
            arrays[name] = a
    shape = tuple(arrays["normtex"].shape)
    if len(shape) != 5:
        raise FileFormatError(f"{path}: normtex has shape {shape}, expected (V, L, H, W, 3)")
    V, L, h, w, c = shape
    expect = {"valid": (V, L, h, w), "shot_ok": (V, L), "missing": (V, L), "view_dir": (V, L, 3), "light_dir": (V, L, 3),
              "nominal_view_dir": (V, 3), "nominal_light_dir": (L, 3)}
    for name, shp in expect.items():
        if name in arrays and tuple(arrays[name].shape) != shp:
            raise FileFormatError(f"{path}: {name} has shape {tuple(arrays[name].shape)}, expected {shp}")
    if c != 3:
        raise FileFormatError(f"{path}: normtex has {c} channels, expected 3")
    if "noise" in arrays and tuple(arrays["noise"].shape) != shape:
        raise FileFormatError(f"{path}: noise has shape {tuple(arrays['noise'].shape)}, expected {shape}")
    for name in ("normtex", "valid") + (("noise",) if "noise" in arrays else ()):
        if tuple(arrays[name].chunks[2:]) != shape[2:len(arrays[name].shape)] or arrays[name].chunks[:2] != (1, 1):
            raise FileFormatError(f"{path}: {name} is not chunked one shot per chunk ({arrays[name].chunks})")
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= VERSION:
        raise FileFormatError(f"{path}: stack format version {version!r} is not one this btfrig reads (1..{VERSION})")
    if version >= 2:  # the chain that carries the CRC (and the byte order) is part of the format
        for name, a in arrays.items():
            chain = _CHAIN if np.dtype(str(a.dtype)).itemsize > 1 else [("bytes", None)] + _CHAIN[1:]
            if _codec_chain(a) != chain:
                raise FileFormatError(f"{path}: array {name!r} has codecs {_codec_chain(a)}, expected {chain}")
    if require_complete and attrs.get("complete") is not True:
        raise FileFormatError(f"{path}: the stack is incomplete (its writing was interrupted or is still running); "
                              f"rerun btfrig postprocess, or pass --allow-incomplete (require_complete=False) "
                              f"to read it anyway")
    st = NormtextureStack(path, g)
    st.__dict__["_arrays"] = {k: a.with_config(_CONFIG) for k, a in arrays.items()}
    if attrs.get("complete") is True:
        st.verify_small_arrays()
        ok = st.shot_ok_mask()
        if mode == "r":
            st.__dict__["_shot_ok"] = ok
            st.__dict__["_nominal"] = (st.nominal_view_dir, st.nominal_light_dir)
        for v in range(V):
            if ok[v].any():
                st._check_present("normtex", v, ok[v])
                st._check_present("valid", v, ok[v])
    return st
