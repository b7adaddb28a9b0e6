"""Figures and the one-page HTML report of ``pureacl demo``.

Every figure function takes plain numpy arrays in the map frame (ENU metres of the town
origin, ``[K, 3]`` rows of x, y, yaw of ``T_body2map``) and writes one PNG; :func:`write_html`
embeds PNGs as base64 so that the page is one self-contained file.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Ellipse, Rectangle  # noqa: E402

__all__ = ["COLOURS", "plot_map", "plot_errors", "plot_latency", "write_html", "cov_ellipse"]

COLOURS = {"GPS only": "tab:orange", "odometry only": "tab:gray", "visual only (PureACL)": "tab:green",
           "fused online": "tab:blue", "smoothed offline": "tab:red"}
CHI2_2DOF_95 = 5.991  # 95 % quantile of chi-square with 2 degrees of freedom


def cov_ellipse(xy: np.ndarray, cov_xy: np.ndarray, colour: str, prob_scale: float = CHI2_2DOF_95,
                **kw) -> Ellipse:
    """The ``prob_scale`` (chi-square) confidence ellipse of a [2, 2] position covariance at ``xy``."""
    w, V = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    w = np.clip(w, 0.0, None)
    angle = float(np.degrees(np.arctan2(V[1, 1], V[0, 1])))
    return Ellipse(tuple(xy), 2 * np.sqrt(prob_scale * w[1]), 2 * np.sqrt(prob_scale * w[0]), angle=angle,
                   fill=False, edgecolor=colour, **kw)


def _tracks(ax, gt: np.ndarray, tracks: Mapping[str, np.ndarray]) -> None:
    ax.plot(gt[:, 0], gt[:, 1], "-", color="white", lw=4, alpha=0.8)
    ax.plot(gt[:, 0], gt[:, 1], "k-", lw=1.5, label="ground truth")
    for name, est in tracks.items():
        if len(est) == 0:
            continue
        dots = name.startswith("GPS") or name.startswith("visual")
        ax.plot(est[:, 0], est[:, 1], "." if dots else "-", color=COLOURS.get(name), ms=2.5, lw=1.2, label=name)


def plot_map(path: str | Path, gt: np.ndarray, tracks: Mapping[str, np.ndarray], fused_cov: np.ndarray,
             sat: tuple[np.ndarray, Sequence[float]] | None, zoom_centre: np.ndarray, zoom_half_m: float = 20.0,
             title: str = "") -> Path:
    """Trajectories over the satellite map (left) and a zoom with 95 % covariance ellipses (right).

    Args:
        gt: [K, 3] ground truth; tracks: name -> [M, 3] estimates; fused_cov: [F, 3, 3] map-frame
            covariances of ``tracks["fused online"]``; sat: (uint8 [S, S, 3], extent
            [east_min, east_max, north_min, north_max] m) or None; zoom_centre: [2] ENU of the zoom.
    """
    fig = Figure(figsize=(15, 7.8), dpi=100, layout="constrained")
    ax0, ax1 = fig.subplots(1, 2)
    fused = tracks.get("fused online", np.zeros((0, 3)))
    for ax in (ax0, ax1):
        if sat is not None:
            ax.imshow(sat[0], extent=list(sat[1]), interpolation="bilinear")
        _tracks(ax, gt, tracks)
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
    step = max(1, len(fused) // 40)
    for i in range(0, len(fused), step):
        ax0.add_patch(cov_ellipse(fused[i, :2], fused_cov[i, :2, :2], "cyan", lw=0.8))
    c = 0.5 * (gt[:, :2].min(0) + gt[:, :2].max(0))
    half = 0.5 * float(np.ptp(gt[:, :2], axis=0).max()) + 15.0
    lim = np.array([[c[0] - half, c[0] + half], [c[1] - half, c[1] + half]])
    if sat is not None:  # shift the square view inside the map where it fits
        ext = np.asarray(sat[1], float).reshape(2, 2)
        for k in range(2):
            shift = max(ext[k, 0] - lim[k, 0], 0.0) + min(ext[k, 1] - lim[k, 1], 0.0)
            lim[k] += shift if lim[k, 1] - lim[k, 0] <= ext[k, 1] - ext[k, 0] else 0.0
    ax0.set_xlim(*lim[0])
    ax0.set_ylim(*lim[1])
    ax0.set_title("whole drive on the satellite map" + ("" if sat is not None else " (no tiles)"))
    near = np.abs(fused[:, :2] - zoom_centre).max(1) < zoom_half_m if len(fused) else np.zeros(0, bool)
    for i in np.flatnonzero(near):
        ax1.add_patch(cov_ellipse(fused[i, :2], fused_cov[i, :2, :2], "cyan", lw=1.0))
    ax1.plot([], [], "-", color="cyan", label="fused 95 % ellipse")
    ax1.set_xlim(zoom_centre[0] - zoom_half_m, zoom_centre[0] + zoom_half_m)
    ax1.set_ylim(zoom_centre[1] - zoom_half_m, zoom_centre[1] + zoom_half_m)
    ax1.set_title(f"zoom ({2 * zoom_half_m:.0f} m wide): fused poses with 95 % position ellipses")
    ax1.legend(loc="upper right", fontsize=8, framealpha=0.9)
    ax0.add_patch(Rectangle(tuple(np.asarray(zoom_centre) - zoom_half_m), 2 * zoom_half_m, 2 * zoom_half_m,
                            fill=False, edgecolor="yellow", lw=2))
    if title:
        fig.suptitle(title)
    fig.savefig(path)
    return Path(path)


def plot_errors(path: str | Path, t0: float, series: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                title: str = "") -> Path:
    """Position and yaw error over time, one line per method.

    Args:
        t0: stamp of the drive start (s); series: name -> (stamps [M], position error [M] m,
            yaw error [M] rad).
    """
    fig = Figure(figsize=(12, 7), dpi=100)
    ax0, ax1 = fig.subplots(2, 1, sharex=True)
    for name, (t, e_pos, e_yaw) in series.items():
        if len(t) == 0:
            continue
        style = "." if name.startswith("GPS") or name.startswith("visual") else "-"
        kw = {"color": COLOURS.get(name), "ms": 2.5, "lw": 1.3, "label": name}
        ax0.plot(t - t0, np.maximum(e_pos, 1e-2), style, **kw)
        ax1.plot(t - t0, np.maximum(np.degrees(np.abs(e_yaw)), 1e-2), style, **kw)
    for ax in (ax0, ax1):
        ax.set_yscale("log")
        ax.set_ylim(bottom=1e-2)
    ax0.set_ylabel("position error (m, log)")
    ax1.set_ylabel("|yaw error| (deg, log)")
    ax1.set_xlabel("time since the drive start (s)")
    for ax in (ax0, ax1):
        ax.grid(True, which="both", alpha=0.3)
    ax0.legend(loc="upper left", fontsize=8, ncol=3)
    ax0.set_title(title or "error against the ground truth over time")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


def plot_latency(path: str | Path, end_to_end_ms: np.ndarray, compute_ms: np.ndarray, title: str = "") -> Path:
    """Histogram of the end-to-end latency (image published -> fused pose received) and of the
    service's PureACL compute time per frame, with medians and 95th percentiles."""
    fig = Figure(figsize=(10, 4.5), dpi=100)
    ax = fig.subplots()
    data = [a for a in (end_to_end_ms, compute_ms) if len(a)]
    hi = max(float(np.percentile(np.concatenate(data), 99.5)) * 1.1, 1.0) if data else 1.0
    bins = np.linspace(0, hi, 50)
    for a, colour, label in ((end_to_end_ms, "tab:blue", "end to end: image published -> fused pose received"),
                             (compute_ms, "tab:green", "service compute: PureACL localize")):
        if len(a) == 0:
            continue
        med, p95 = float(np.median(a)), float(np.percentile(a, 95))
        ax.hist(np.clip(a, 0, hi), bins=bins, color=colour, alpha=0.55,
                label=f"{label} (median {med:.0f} ms, p95 {p95:.0f} ms)")
        ax.axvline(med, color=colour, lw=1.5)
        ax.axvline(p95, color=colour, lw=1.5, ls="--")
    ax.set_xlabel("latency (ms); solid line: median, dashed: 95th percentile")
    ax.set_ylabel("frames")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.set_title(title or "service latency per processed frame")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


def _table_html(columns: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #bbb;padding:4px 10px;text-align:right}
th{background:#eee}td:first-child,th:first-child{text-align:left}img{max-width:100%;border:1px solid #ddd}
figcaption{color:#555;font-size:0.9em;margin-bottom:2em}pre{background:#f6f6f6;padding:0.6em;overflow-x:auto}"""


def write_html(path: str | Path, title: str, intro: str, columns: Sequence[str], rows: Sequence[Sequence[object]],
               figures: Sequence[tuple[str, str | Path, str]], details: Mapping[str, object]) -> Path:
    """One self-contained page: intro, results table, figures (heading, PNG path, caption; the
    PNG is embedded as base64) and a details list."""
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1><div>{intro}</div>",
             "<h2>Results</h2>", _table_html(columns, rows)]
    for heading, png, caption in figures:
        data = base64.b64encode(Path(png).read_bytes()).decode("ascii")
        parts.append(f"<h2>{html.escape(heading)}</h2><figure><img alt='{html.escape(heading)}' "
                     f"src='data:image/png;base64,{data}'><figcaption>{caption}</figcaption></figure>")
    items = "".join(f"<tr><td>{html.escape(str(k))}</td><td style='text-align:left'>{html.escape(str(v))}</td></tr>"
                    for k, v in details.items())
    parts.append(f"<h2>Run details</h2><table>{items}</table></body></html>")
    Path(path).write_text("\n".join(parts))
    return Path(path)
