"""Snapshot pictures: plot_snapshot content, PNG file, rgb_array."""

import numpy as np
import pytest
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from uavlink.env.render import plot_snapshot, render_rgb_array, save_snapshot_png, snapshot_arrays
from uavlink.world import WorldParams, initial_state

P = WorldParams(num_uavs=3, num_nodes=4)
UAV = np.array([[10.0, 10.0], [30.0, 10.0], [80.0, 80.0]])
NODE = np.array([[12.0, 10.0], [50.0, 50.0], [80.0, 85.0], [95.0, 5.0]])
COVERED = np.array([True, False, True, False])
SNR = np.array([[0.0, 13.3, -5.0], [13.3, 0.0, -4.0], [-5.0, -4.0, 0.0]])
ADJ = SNR >= 10.0
np.fill_diagonal(ADJ, False)


def _axes():
    fig = Figure()
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


@pytest.mark.parametrize("obs, circles", [("po", 6), ("fo", 3)])
def test_plot_snapshot_draws_discs_links_and_nodes(obs, circles):
    fig, ax = _axes()
    links = plot_snapshot(ax, UAV, NODE, COVERED, SNR, ADJ, P.replace(obs=obs), trails=np.stack([UAV - 1, UAV]))
    assert isinstance(links, LineCollection)
    assert len(links.get_segments()) == 1  # only the 0-1 link is at or above tau
    np.testing.assert_allclose(links.get_array(), [13.3])
    assert sum(isinstance(p, Circle) for p in ax.patches) == circles  # r_cov discs (+ r_s under PO)
    radii = sorted({p.get_radius() for p in ax.patches if isinstance(p, Circle)})
    assert radii == ([12.0, 30.0] if obs == "po" else [12.0])
    assert len(fig.axes) == 2  # the axes and the SNR colorbar
    assert ax.get_legend() is not None
    fig.canvas.draw()


def test_save_snapshot_png(tmp_path):
    path = tmp_path / "snap.png"
    save_snapshot_png(path, UAV, NODE, COVERED, SNR, ADJ, P, title="test")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_render_rgb_array_from_a_torch_state():
    state = initial_state(torch.arange(2, dtype=torch.int64), P, torch.float32)
    arrays = snapshot_arrays(state, P, index=1)
    assert arrays["uav_xy"].shape == (3, 2) and arrays["adjacency"].dtype == np.bool_
    img = render_rgb_array(**arrays, params=P, size_px=(320, 360), dpi=80)
    assert img.shape == (360, 320, 3) and img.dtype == np.uint8
    again = render_rgb_array(**arrays, params=P, size_px=(320, 360), dpi=80)  # the cached figure is reused
    assert np.array_equal(img, again)


@pytest.mark.parametrize("size_px", [(480, 520), (320, 347), (960, 1040)])
def test_render_title_and_colour_bar_do_not_overlap(size_px):
    from uavlink.env import render

    title = "ours_5x10_rc_po.pt: RC+PO M=5 N=10 seed 0\nt=20.0 s  coverage 0.55"
    render.close_cached_figures()
    render_rgb_array(UAV, NODE, COVERED, SNR, ADJ, P, title=title, size_px=size_px)
    ((fig, ax, text),) = render._FIGURES.values()
    r = fig.canvas.get_renderer()
    cax = next(a for a in fig.axes if a is not ax)
    t_box, map_box, bar_box = text.get_window_extent(r), ax.get_window_extent(r), cax.get_window_extent(r)
    assert text.get_text() == title
    assert t_box.y0 >= max(map_box.y1, bar_box.y1), "the title overlaps the map or the colour bar"
    assert 0 <= t_box.x0 and t_box.x1 <= fig.bbox.x1 and t_box.y1 <= fig.bbox.y1, "the title leaves the frame"
    assert abs(bar_box.y1 - map_box.y1) < 1.5 and abs(bar_box.y0 - map_box.y0) < 1.5, "bar and map differ in height"
    assert map_box.x1 < bar_box.x0
    for label in cax.get_yticklabels():
        if label.get_text():
            box = label.get_window_extent(r)
            assert box.y1 <= t_box.y0 + 1 and box.x1 <= fig.bbox.x1, f"tick label {label.get_text()} is cut off"
    render.close_cached_figures()
