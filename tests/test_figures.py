"""igevpp.figures: the pair sheets (left image, disparity, error map) and the benchmark chart, decoded with
Pillow: their sizes follow the documented layout and the panels show the values in the colours of their
colormaps (matplotlib's own colormap the oracle)."""

import sys

import matplotlib
import numpy as np
import pytest
from PIL import Image

from igevpp import figures
from igevpp.extras import MissingExtraError

HEIGHT, WIDTH = 40, 64  # shown at scale 6 (the shorter side enlarged to 240 px)


def quadrants(values) -> np.ndarray:
    """An ``[HEIGHT, WIDTH]`` map of four constant quadrants (top-left, top-right, bottom-left, bottom-right)."""
    out = np.empty((HEIGHT, WIDTH))
    (a, b), (c, d) = np.reshape(values, (2, 2))
    out[:HEIGHT // 2, :WIDTH // 2], out[:HEIGHT // 2, WIDTH // 2:] = a, b
    out[HEIGHT // 2:, :WIDTH // 2], out[HEIGHT // 2:, WIDTH // 2:] = c, d
    return out


def quadrant_centres(left: int, top: int, scale: float):
    """Sheet pixels ``(x, y)`` at the centres of a panel's four quadrants, in the order of :func:`quadrants`."""
    return [(left + round((x + 0.5) * WIDTH / 2 * scale), top + round((y + 0.5) * HEIGHT / 2 * scale))
            for y in (0, 1) for x in (0, 1)]


def colour(colormap: str, value: float, low: float, high: float) -> np.ndarray:
    return np.round(255 * np.asarray(matplotlib.colormaps[colormap]((value - low) / (high - low)))[:3])


def test_sheet_layout_and_colours(tmp_path):
    left = np.stack([quadrants([10, 80, 150, 220]).astype(np.uint8)] * 3, axis=2)
    left[..., 1] = 255 - left[..., 1]
    disp = quadrants([10.0, 20.0, 30.0, 40.0])
    gt = disp + quadrants([0.0, 1.0, 3.0, 0.0])
    valid = quadrants([1, 1, 1, 0]).astype(bool)  # no ground truth in the last quadrant
    panels = figures.pair_panels(left, disp, gt, valid, {"epe": 4 / 3, "bad2": 100 / 3}, name="pair")
    size = figures.save_sheet(str(tmp_path / "sheet.png"), panels)

    scale = 240 / HEIGHT
    panel_w, panel_h = round(WIDTH * scale), round(HEIGHT * scale)
    expected = (2 * figures.MARGIN + 3 * panel_w + 2 * figures.COLORBAR + 2 * figures.GAP,
                2 * figures.MARGIN + figures.TITLE + panel_h)
    with Image.open(tmp_path / "sheet.png") as image:
        assert image.format == "PNG" and image.size == size == expected
        pixels = np.asarray(image.convert("RGB")).astype(int)
    top = figures.MARGIN + figures.TITLE
    lefts = [figures.MARGIN + i * (panel_w + figures.GAP) + max(0, i - 1) * figures.COLORBAR for i in range(3)]
    for (x, y), rgb in zip(quadrant_centres(lefts[0], top, scale), left.reshape(-1, 3)[
            [0, WIDTH - 1, (HEIGHT - 1) * WIDTH, HEIGHT * WIDTH - 1]]):
        np.testing.assert_allclose(pixels[y, x], rgb, atol=2)
    for (x, y), value in zip(quadrant_centres(lefts[1], top, scale), (10, 20, 30, 40)):
        np.testing.assert_allclose(pixels[y, x], colour("jet", value, 10, 40), atol=2)
    error_range = np.percentile([0, 1, 3], 99)  # the error panel's top: the 99th percentile of the counted errors
    for (x, y), value in zip(quadrant_centres(lefts[2], top, scale)[:3], (0.0, 1.0, 3.0)):
        np.testing.assert_allclose(pixels[y, x], colour("inferno", value, 0, error_range), atol=2)
    x, y = quadrant_centres(lefts[2], top, scale)[3]
    np.testing.assert_allclose(pixels[y, x], np.round(255 * np.asarray(figures.INVALID_COLOR)), atol=2)


def test_wide_images_stack_and_large_ones_shrink(tmp_path):
    wide = np.tile(np.linspace(0, 50, 400), (100, 1))  # aspect 4 (KITTI's is 3.3): a column of panels
    size = figures.save_sheet(str(tmp_path / "wide.png"), figures.pair_panels(np.zeros((100, 400, 3), np.uint8),
                                                                                wide, wide, wide > 0))
    panel_w, panel_h = 400 * 2.4, 100 * 2.4  # scale 240 / 100
    expected = (2 * figures.MARGIN + panel_w + figures.COLORBAR,
                2 * figures.MARGIN + 3 * (figures.TITLE + panel_h) + 2 * figures.GAP)
    with Image.open(tmp_path / "wide.png") as image:
        assert image.size == size == expected
    size = figures.save_sheet(str(tmp_path / "big.png"), [figures.disparity_panel(np.ones((1600, 2400)))])
    with Image.open(tmp_path / "big.png") as image:  # the longer side reduced to 1200 px
        assert image.size == size == (2 * figures.MARGIN + 1200 + figures.COLORBAR, 2 * figures.MARGIN +
                                      figures.TITLE + 800)


def test_panel_titles_state_the_range_and_scores():
    panel = figures.disparity_panel(np.array([[1.5, np.inf], [np.nan, 42.25]]))
    assert panel.title == "disparity: 1.50 .. 42.25 px" and panel.value_range == (1.5, 42.25)
    error = figures.error_panel(np.zeros((2, 2)), np.full((2, 2), 3.0), np.ones((2, 2), bool),
                                {"epe": 3.0, "bad2": 100.0})
    assert "EPE 3.000 px, Bad-2 100.00 %" in error.title
    assert [p.title for p in figures.pair_panels(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2)), name="im0")][0] == \
        "left image: im0"
    with pytest.raises(ValueError, match="different sizes"):
        figures.save_sheet("x.png", [panel, figures.disparity_panel(np.zeros((3, 3)))])


def test_bench_chart(tmp_path):
    rows = [{"op": "gwc_volume", "case": "kitti", "dtype": "float32", "pass": "fwd", "speedup": 3.5},
            {"op": "gwc_volume", "case": "kitti", "dtype": "float32", "pass": "fwd+bwd", "speedup": 80.0,
             "memory_ratio": 0.4},
            {"op": "network", "case": "middlebury-F", "dtype": "float32", "pass": "infer",
             "note": "reference: out of memory"}]
    size = figures.save_bench_chart(str(tmp_path / "chart.png"), rows, "title")
    with Image.open(tmp_path / "chart.png") as image:
        assert image.format == "PNG" and image.size == size == (1200, 150 + 28 * len(rows))
        pixels = np.asarray(image.convert("RGB")).astype(int)
    blue, orange = (np.round(255 * np.asarray(matplotlib.colors.to_rgb(c))) for c in ("tab:blue", "tab:orange"))
    assert (np.abs(pixels - blue).max(axis=2) <= 2).sum() > 500  # the fwd bar ...
    assert (np.abs(pixels - orange).max(axis=2) <= 2).sum() > 2 * 500  # ... and the two fwd+bwd bars
    with pytest.raises(ValueError, match="no benchmark rows"):
        figures.save_bench_chart(str(tmp_path / "empty.png"), [])


def test_without_matplotlib_the_message_names_the_extra(tmp_path, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, name, None)  # as if matplotlib were not installed
    with pytest.raises(MissingExtraError, match=r"drawing pictures needs matplotlib, which is not installed: "
                                                r"pip install 'igev_ext\[tools\]' \(or pip install matplotlib\)"):
        figures.save_sheet(str(tmp_path / "x.png"), [figures.disparity_panel(np.zeros((4, 4)))])
