"""Pictures of DroneConnect in the spirit of the paper's Fig. 1 and 3.

``plot_snapshot`` draws one scene on a matplotlib ``Axes``: the area frame,
UAVs with their coverage discs (r_cov), the sensing radius (dashed, under
PO), ground nodes marked covered or not, RC links shaded by SNR with a
colorbar, optional trajectory trails, and a legend. It is pure (it only
draws on the axes it is given), so the env's ``rgb_array`` render, the
``uavlink animate`` command and the flight stack's ``summary.png`` share it.

Only the object-oriented matplotlib API with the Agg canvas is used: no
pyplot, no global figure state, no display needed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from uavlink.world import WorldParams, comm_graph, coverage_stats

SNR_SPAN_DB = 25.0
"""The link colour scale runs from tau to tau + SNR_SPAN_DB."""

_LINK_CMAP = "viridis"
_UAV_COLOURS = (
    "tab:blue",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
    "tab:red",
    "tab:green",
)


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def uav_colour(i: int) -> str:
    return _UAV_COLOURS[i % len(_UAV_COLOURS)]


def plot_snapshot(
    ax: Any,
    uav_xy: Any,
    node_xy: Any,
    covered: Any,
    snr_db: Any,
    adjacency: Any,
    params: WorldParams,
    trails: Any = None,
    *,
    title: str | None = None,
    colorbar: bool = True,
    legend: bool = True,
) -> Any:
    """Draw one DroneConnect scene on ``ax``; returns the link ``LineCollection``.

    Args:
        ax: a matplotlib Axes.
        uav_xy: [M, 2] UAV positions, m, env frame (x east, y north).
        node_xy: [N, 2] ground-node positions, m.
        covered: [N] bool, node within r_cov of some UAV.
        snr_db: [M, M] link SNR in dB (only the upper triangle is read).
        adjacency: [M, M] bool comm graph; a line is drawn for each edge.
        params: the world parameters (area, r_cov, r_s, obs, comm, tau).
        trails: optional [T, M, 2] UAV positions over time, m.
        title: optional axes title.
        colorbar: add an SNR colorbar for the links (needs ``ax.figure``).
        legend: add a legend below the axes.
    """
    uav_xy, node_xy = _np(uav_xy).reshape(-1, 2), _np(node_xy).reshape(-1, 2)
    covered = _np(covered).astype(bool).reshape(-1)
    snr_db, adjacency = _np(snr_db), _np(adjacency).astype(bool)
    m = uav_xy.shape[0]
    area = params.area_m
    pad = 0.04 * area

    _draw_discs(ax, uav_xy, params)
    if trails is not None:
        trails = _np(trails).reshape(-1, m, 2)
        for i in range(m):
            ax.plot(trails[:, i, 0], trails[:, i, 1], color=uav_colour(i), linewidth=1.0, alpha=0.7, zorder=3)

    links = _draw_links(ax, uav_xy, snr_db, adjacency, params, colorbar)
    _draw_marks(ax, uav_xy, node_xy, covered)

    ax.set_xlim(-pad, area + pad)
    ax.set_ylim(-pad, area + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    if title:
        ax.set_title(title, fontsize=10)
    if legend:
        _legend(ax, params, with_trails=trails is not None)
    return links


def _draw_discs(ax: Any, uav_xy: np.ndarray, params: WorldParams) -> None:
    """The area frame, each UAV's coverage disc and (under PO) its dashed sensing circle."""
    m = uav_xy.shape[0]
    area = params.area_m
    ax.add_patch(Rectangle((0.0, 0.0), area, area, fill=False, edgecolor="black", linewidth=1.2, zorder=1))
    for i in range(m):
        c = uav_colour(i)
        ax.add_patch(
            Circle(
                tuple(uav_xy[i]),
                params.coverage_radius_m,
                facecolor=c,
                alpha=0.15,
                edgecolor=c,
                linewidth=0.8,
                zorder=2,
            )
        )
        if params.obs == "po":
            ax.add_patch(
                Circle(
                    tuple(uav_xy[i]),
                    params.sensing_radius_m,
                    fill=False,
                    edgecolor=c,
                    linestyle="--",
                    linewidth=0.7,
                    alpha=0.6,
                    zorder=2,
                )
            )


def _draw_links(
    ax: Any, uav_xy: np.ndarray, snr_db: np.ndarray, adjacency: np.ndarray, params: WorldParams, colorbar: bool
) -> Any:
    """One line per comm-graph edge, coloured by its SNR (and the colorbar) -> the ``LineCollection``."""
    m = uav_xy.shape[0]
    iu, ju = np.triu_indices(m, k=1)
    edge = adjacency[iu, ju]
    segments = np.stack([uav_xy[iu[edge]], uav_xy[ju[edge]]], axis=1) if edge.any() else np.zeros((0, 2, 2))
    tau = params.channel.tau_db
    norm = Normalize(vmin=tau, vmax=tau + SNR_SPAN_DB, clip=True)
    links = LineCollection(segments, cmap=_LINK_CMAP, norm=norm, linewidths=2.0, zorder=4)
    links.set_array(snr_db[iu[edge], ju[edge]] if edge.any() else np.zeros(0))
    ax.add_collection(links)
    if colorbar and getattr(ax, "figure", None) is not None:
        cb = ax.figure.colorbar(links, ax=ax, fraction=0.046, pad=0.03)
        cb.set_label("link SNR (dB)" + (" (UC: all pairs linked)" if params.comm == "uc" else ""))
    return links


def _draw_marks(ax: Any, uav_xy: np.ndarray, node_xy: np.ndarray, covered: np.ndarray) -> None:
    """The ground nodes (covered: green dots, not: red crosses) and the numbered UAV markers."""
    m = uav_xy.shape[0]
    if covered.any():
        ax.scatter(
            node_xy[covered, 0],
            node_xy[covered, 1],
            s=28,
            c="tab:green",
            marker="o",
            edgecolors="black",
            linewidths=0.5,
            zorder=5,
        )
    if (~covered).any():
        ax.scatter(node_xy[~covered, 0], node_xy[~covered, 1], s=32, c="tab:red", marker="x", linewidths=1.5, zorder=5)
    for i in range(m):
        ax.scatter(
            [uav_xy[i, 0]],
            [uav_xy[i, 1]],
            s=90,
            c=uav_colour(i),
            marker="^",
            edgecolors="black",
            linewidths=0.8,
            zorder=6,
        )
        ax.annotate(str(i), tuple(uav_xy[i]), xytext=(5, 5), textcoords="offset points", fontsize=8, zorder=7)


def _legend(ax: Any, params: WorldParams, *, with_trails: bool) -> None:
    """The legend below the axes: UAV, coverage disc, nodes, link (and sensing radius, trajectory)."""
    handles = [
        Line2D(
            [],
            [],
            marker="^",
            color="w",
            markerfacecolor="tab:blue",
            markeredgecolor="black",
            markersize=9,
            label="UAV",
        ),
        Line2D(
            [],
            [],
            marker="o",
            color="w",
            markerfacecolor="tab:blue",
            alpha=0.3,
            markersize=12,
            label=f"coverage r_cov = {params.coverage_radius_m:g} m",
        ),
        Line2D(
            [],
            [],
            marker="o",
            color="w",
            markerfacecolor="tab:green",
            markeredgecolor="black",
            markersize=6,
            label="node, covered",
        ),
        Line2D([], [], marker="x", color="tab:red", linestyle="", markersize=6, label="node, uncovered"),
        Line2D([], [], color=_link_colour(), linewidth=2, label=f"{params.comm.upper()} link"),
    ]
    if params.obs == "po":
        handles.append(
            Line2D([], [], color="gray", linestyle="--", label=f"sensing r_s = {params.sensing_radius_m:g} m")
        )
    if with_trails:
        handles.append(Line2D([], [], color="gray", linewidth=1.0, label="trajectory"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=7, frameon=False)


def _link_colour() -> Any:
    from matplotlib import colormaps

    return colormaps[_LINK_CMAP](0.6)


def snapshot_arrays(state: Any, params: WorldParams, index: int = 0) -> dict[str, np.ndarray]:
    """The ``plot_snapshot`` arrays of env ``index`` of a batched WorldState (numpy or torch)."""
    snr, adj = comm_graph(state, params)
    stats = coverage_stats(state.uav_pos_m, state.node_pos_m, params)
    return {
        "uav_xy": _np(state.uav_pos_m[index]),
        "node_xy": _np(state.node_pos_m[index]),
        "covered": _np(stats.covered[index]),
        "snr_db": _np(snr[index]),
        "adjacency": _np(adj[index]),
    }


def _new_figure(size_px: tuple[int, int], dpi: int) -> Figure:
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_snapshot_png(
    path: Any,
    uav_xy: Any,
    node_xy: Any,
    covered: Any,
    snr_db: Any,
    adjacency: Any,
    params: WorldParams,
    trails: Any = None,
    *,
    title: str | None = None,
    size_px: tuple[int, int] = (800, 860),
    dpi: int = 100,
) -> None:
    """Write a ``plot_snapshot`` figure to ``path`` as PNG."""
    fig = _new_figure(size_px, dpi)
    ax = fig.add_subplot(1, 1, 1)
    plot_snapshot(ax, uav_xy, node_xy, covered, snr_db, adjacency, params, trails, title=title)
    fig.tight_layout()
    fig.savefig(path, format="png")


_FIGURES: dict[tuple[Any, ...], tuple[Figure, Any, Any]] = {}


def _frame_layout(fig: Figure, size_px: tuple[int, int]) -> tuple[Any, Any, Any]:
    """The map axes, the SNR colour-bar axes and the title of a render figure.

    The map is square (equal aspect), so its axes are sized square in pixels and the colour bar is given
    exactly the map's height: a taller bar would stick out above the map (its top tick label cut off at
    the figure's edge). The title is a figure text over the full width, wrapped at the figure's edges,
    above both the map and the bar, so the bar never covers the end of a long title (its coverage).
    """
    w_px, h_px = size_px
    side_px = min(0.70 * w_px, 0.66 * h_px)
    # The map's top 44 px below the figure's top (room for two title lines); at least 20% below it for
    # the x label and the legend.
    left, bottom = 0.12, max(0.2, 1.0 - (44.0 + side_px) / h_px)
    ax = fig.add_axes((left, bottom, side_px / w_px, side_px / h_px))
    cax = fig.add_axes((left + side_px / w_px + 0.03, bottom, 0.03, side_px / h_px))
    title = fig.text(0.5, 1.0 - 6.0 / h_px, "", ha="center", va="top", fontsize=9, wrap=True)
    return ax, cax, title


def render_rgb_array(
    uav_xy: Any,
    node_xy: Any,
    covered: Any,
    snr_db: Any,
    adjacency: Any,
    params: WorldParams,
    trails: Any = None,
    *,
    title: str | None = None,
    size_px: tuple[int, int] = (480, 520),
    dpi: int = 80,
) -> np.ndarray:
    """``plot_snapshot`` rendered to a uint8 [H, W, 3] image (H = size_px[1], W = size_px[0]).

    The figure, its axes and the SNR colorbar are cached per (size, dpi, params);
    each frame only removes and redraws the scene's artists.
    """
    key = (int(size_px[0]), int(size_px[1]), int(dpi), params)
    cached = _FIGURES.get(key)
    if cached is None:
        fig = _new_figure(size_px, dpi)
        ax, cax, title_text = _frame_layout(fig, (int(size_px[0]), int(size_px[1])))
        links = plot_snapshot(ax, uav_xy, node_xy, covered, snr_db, adjacency, params, trails, colorbar=False)
        cb = fig.colorbar(links, cax=cax)
        cb.set_label("link SNR (dB)", fontsize=8)
        cb.ax.tick_params(labelsize=7)
        _FIGURES[key] = (fig, ax, title_text)
    else:
        fig, ax, title_text = cached
        for artist in [*ax.patches, *ax.collections, *ax.lines, *ax.texts]:
            artist.remove()
        plot_snapshot(ax, uav_xy, node_xy, covered, snr_db, adjacency, params, trails, colorbar=False)
    title_text.set_text(title or "")
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def close_cached_figures() -> None:
    """Drop the cached render figures (``env.close()`` calls this)."""
    _FIGURES.clear()
