"""Figures for the run report, each returned as PNG bytes (matplotlib Agg, no pyplot state).

Every function takes plain numpy arrays (already read from the run, the stack or the
summary) and returns ``bytes`` of a PNG image, so the report can embed it as base64 and
tests can decode it. Using ``Figure`` + ``FigureCanvasAgg`` directly keeps this free of
pyplot's global state, so it is safe on Dask workers and in threads.
"""

from __future__ import annotations

import io
import logging

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from btfrig.frames import angles_from_dir

log = logging.getLogger(__name__)

__all__ = [
    "STATUS_MEASURED", "STATUS_FLAGGED", "STATUS_MISSING",
    "png_bytes", "plot_sampling", "plot_timeline", "plot_residuals", "plot_delta_e",
    "plot_eigenvalues", "plot_reconstruction", "to_srgb8", "difference_image",
]

STATUS_MISSING, STATUS_FLAGGED, STATUS_MEASURED = 0, 1, 2
_STATUS_COLOURS = ["#b0b0b0", "#f28e2b", "#2ca02c"]
_STATUS_NAMES = ["missing", "flagged", "measured"]


def png_bytes(fig: Figure, *, dpi: int = 90) -> bytes:
    """Render ``fig`` to PNG bytes."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def _polar_xy(dirs):
    """Map sample-local unit directions (N, 3) to a polar disc: radius = theta in degrees."""
    theta, phi = angles_from_dir(np.asarray(dirs, np.float64).reshape(-1, 3))
    return phi, np.degrees(theta)


def plot_sampling(view_dirs, light_dirs, status) -> bytes:
    """The sampling on the hemisphere and the state of every shot.

    Parameters
    ----------
    view_dirs : array_like (V, 3), light_dirs : (L, 3)
        Nominal sample-local unit directions.
    status : ndarray (V, L) int
        ``STATUS_MEASURED``, ``STATUS_FLAGGED`` or ``STATUS_MISSING`` per shot.

    Returns
    -------
    bytes : PNG. Left: view directions on the hemisphere (polar: radius theta in degrees,
    angle phi), coloured by the fraction of their light shots that were measured;
    middle: light directions likewise; right: the full V x L status matrix.
    """
    status = np.asarray(status)
    fig = Figure(figsize=(13, 4.2))
    for k, (dirs, axis, title) in enumerate(((view_dirs, 1, "view directions"),
                                             (light_dirs, 0, "light directions"))):
        ax = fig.add_subplot(1, 3, k + 1, projection="polar")
        phi, theta_deg = _polar_xy(dirs)
        frac = (status == STATUS_MEASURED).mean(axis=axis) if status.size else np.zeros(len(phi))
        flagged = (status == STATUS_FLAGGED).any(axis=axis) if status.size else np.zeros(len(phi), bool)
        sc = ax.scatter(phi, theta_deg, c=frac, cmap="RdYlGn", vmin=0, vmax=1, s=40,
                        edgecolors=np.where(flagged, "#d62728", "k"), linewidths=np.where(flagged, 1.8, 0.4))
        ax.set_ylim(0, 90)
        ax.set_yticks([30, 60, 90])
        ax.set_rlabel_position(100)
        ax.set_title(f"{title} ({len(phi)})\ncolour: fraction measured; red rim: has flagged shots", fontsize=9)
        fig.colorbar(sc, ax=ax, shrink=0.6, pad=0.1)
    ax = fig.add_subplot(1, 3, 3)
    cmap = ListedColormap(_STATUS_COLOURS)
    ax.imshow(status, cmap=cmap, vmin=-0.5, vmax=2.5, interpolation="nearest", aspect="auto")
    ax.set_xlabel("light index")
    ax.set_ylabel("view index")
    counts = [int((status == s).sum()) for s in range(3)]
    ax.set_title("shots: " + ", ".join(f"{n} {_STATUS_NAMES[s]}" for s, n in reversed(list(enumerate(counts)))),
                 fontsize=9)
    for s in range(3):
        ax.plot([], [], "s", color=_STATUS_COLOURS[s], label=_STATUS_NAMES[s])
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    return png_bytes(fig)


def plot_timeline(actual_t_s, *, predicted_t_s=None, events=()) -> bytes:
    """Shots completed over time, actual (journal) and, when known, predicted.

    Parameters
    ----------
    actual_t_s : array_like (N,)
        Seconds since the run started at which each shot record was written.
    predicted_t_s : array_like (M,) or None
        Predicted completion time of each planned shot, seconds since start.
    events : iterable of (t_s, label)
        Faults, pauses and resumes, drawn as vertical lines.
    """
    fig = Figure(figsize=(9, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    a = np.sort(np.asarray(actual_t_s, np.float64))
    ax.step(a / 60, np.arange(1, len(a) + 1), where="post", label=f"actual ({len(a)} shots)", color="#1f77b4")
    if predicted_t_s is not None and len(predicted_t_s):
        p = np.asarray(predicted_t_s, np.float64)
        ax.plot(p / 60, np.arange(1, len(p) + 1), "--", color="#7f7f7f", label=f"predicted ({len(p)} planned)")
    for t, label in events:
        ax.axvline(t / 60, color="#d62728", lw=0.8, alpha=0.7)
        ax.text(t / 60, 0.98, f" {label}", rotation=90, va="top", fontsize=7, color="#d62728",
                transform=ax.get_xaxis_transform())
    ax.set_xlabel("time since start [min]")
    ax.set_ylabel("shots done")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return png_bytes(fig)


def plot_residuals(theta_deg, residual_px, *, label="registration residual") -> bytes:
    """Registration residuals (pixels) against view elevation (degrees), one point per shot or row."""
    theta_deg = np.asarray(theta_deg, np.float64)
    residual_px = np.asarray(residual_px, np.float64)
    fig = Figure(figsize=(7, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    ax.scatter(theta_deg, residual_px, s=12, alpha=0.6, color="#1f77b4", label=label)
    levels = np.unique(np.round(theta_deg, 1))
    if len(levels) <= 20:
        med = [np.nanmedian(residual_px[np.round(theta_deg, 1) == t]) for t in levels]
        ax.plot(levels, med, "-o", color="#d62728", ms=4, label="median per elevation")
    ax.set_xlabel("view elevation theta_v [deg]")
    ax.set_ylabel("residual [px]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return png_bytes(fig)


def plot_delta_e(delta_e, *, names=None) -> bytes:
    """CIEDE2000 colour difference per colour-chart patch (bar chart, mean and max in the title)."""
    de = np.asarray(delta_e, np.float64)
    names = list(names) if names is not None else [str(i) for i in range(len(de))]
    fig = Figure(figsize=(10, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    colours = np.where(de < 2, "#2ca02c", np.where(de < 4, "#f28e2b", "#d62728"))
    ax.bar(np.arange(len(de)), de, color=colours)
    ax.set_xticks(np.arange(len(de)))
    ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("dE00")
    ax.set_title(f"colour chart CIEDE2000: mean {np.nanmean(de):.2f}, max {np.nanmax(de):.2f}", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    return png_bytes(fig)


def plot_eigenvalues(eigenvalues: dict) -> bytes:
    """Eigenvalue decay per view slot (as the seed's Fig. 5.8), log scale.

    ``eigenvalues`` maps a label (e.g. ``"view 0 (theta 0, phi 0)"``) to a 1-D array of
    eigenvalues of that slot's centred light-image matrix, largest first.
    """
    fig = Figure(figsize=(7, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    for label, ev in eigenvalues.items():
        ev = np.asarray(ev, np.float64)
        ev = ev[ev > 1e-12 * max(ev.max(initial=0.0), 1e-300)]  # below that it is rounding noise
        ax.semilogy(np.arange(1, len(ev) + 1), ev, "-o", ms=3, label=label)
    ax.set_xlabel("component")
    ax.set_ylabel("eigenvalue")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return png_bytes(fig)


def to_srgb8(texture) -> np.ndarray:
    """Reflectance-factor texture (H, W, 3), linear sRGB, to 8-bit sRGB for display (clipped at 1)."""
    x = np.clip(np.nan_to_num(np.asarray(texture, np.float64)), 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(srgb * 255).astype(np.uint8)


def difference_image(original, reconstructed) -> tuple[np.ndarray, np.ndarray]:
    """The seed's Fig. 5.7 difference image: length of the 8-bit RGB error vector, green 0 to red 255.

    Returns the (H, W, 3) uint8 colour image and the error length (H, W) in 8-bit units.
    """
    e = np.linalg.norm(to_srgb8(original).astype(np.float64) - to_srgb8(reconstructed), axis=-1)
    t = np.clip(e / 255.0, 0, 1)
    img = np.stack([t, 1 - t, np.zeros_like(t)], axis=-1)
    return np.round(img * 255).astype(np.uint8), e


def plot_reconstruction(rows) -> bytes:
    """Original / reconstructed / difference images for chosen directions (Fig. 5.7).

    ``rows`` is a list of ``(label, original (H, W, 3), [(name, reconstructed (H, W, 3)), ...])``.
    Per direction: top row the original and each reconstruction, bottom row the difference
    image under each reconstruction (green 0 ... red 255 of the 8-bit RGB error length).
    """
    ncol = 1 + max((len(r[2]) for r in rows), default=0)
    fig = Figure(figsize=(2.4 * ncol, 4.8 * max(1, len(rows))))
    grid = fig.add_gridspec(2 * max(1, len(rows)), ncol)
    for r, (label, orig, recs) in enumerate(rows):
        ax = fig.add_subplot(grid[2 * r, 0])
        ax.imshow(to_srgb8(orig), interpolation="nearest")
        ax.set_title(f"{label}\noriginal", fontsize=7)
        ax.set_axis_off()
        for c, (name, rec) in enumerate(recs, start=1):
            diff, e = difference_image(orig, rec)
            for k, (img, title) in enumerate(((to_srgb8(rec), name), (diff, f"difference, mean {e.mean():.1f}/255"))):
                ax = fig.add_subplot(grid[2 * r + k, c])
                ax.imshow(img, interpolation="nearest")
                ax.set_title(title, fontsize=7)
                ax.set_axis_off()
    return png_bytes(fig)
