"""The tools' pictures, drawn with matplotlib (an optional package: ``pip install 'igev_ext[tools]'``).

- :func:`save_sheet`: panels side by side (stacked for wide images such as KITTI's): the left image, a
  disparity with its colour bar and value range, and with ground truth the error map. ``igev demo``
  writes the disparity alone and the whole sheet; ``igev eval --save DIR`` a sheet per pair.
- :func:`save_bench_chart`: ``igev bench --plot``: native-vs-reference speed-up and memory ratio per
  op, case and pass.

Layout (pixels, at :data:`DPI`): every image is shown at one scale ``s`` (:func:`display_scale`), so an
``[H, W]`` pair gives panels of ``round(H * s) x round(W * s)``, each under a :data:`TITLE`-high title
band; a panel with a colour bar is :data:`COLORBAR` wider; panels are :data:`GAP` apart and the sheet
has a :data:`MARGIN` all round (:func:`sheet_size`).
"""

import os
from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from .extras import require

DPI = 100
MARGIN, GAP, TITLE, COLORBAR = 10, 20, 40, 90  # pixels
COLORBAR_WIDTH = 16  # of COLORBAR; the rest is its gap and tick labels
MIN_SIDE, MAX_SIDE = 240, 1200  # small images are enlarged to show at least this, large ones reduced
DISPARITY_COLORMAP = "jet"  # the official demo_imgs.py writes its disparities with plt.imsave(cmap='jet')
ERROR_COLORMAP = "inferno"
INVALID_COLOR = (0.55, 0.55, 0.55)  # pixels without a value (no ground truth, non-finite)
STACK_ASPECT = 2.0  # images wider than this (W / H) are stacked in a column rather than set in a row


def chart_formats() -> Tuple[str, ...]:
    """The extensions :func:`save_bench_chart` writes: matplotlib's formats (``.png``, ``.svg``, ``.pdf``, ...)."""
    canvas = require("matplotlib.backend_bases", "drawing pictures").FigureCanvasBase
    return tuple(f".{extension}" for extension in sorted(canvas.get_supported_filetypes()))


class Panel(NamedTuple):
    """One picture of a sheet.

    Attributes:
        title: Shown above it (may hold a newline).
        image: ``uint8`` ``[H, W, 3]`` (shown as is) or ``float`` ``[H, W]`` values (coloured).
        colormap: matplotlib colormap name for values; ``None`` for an RGB image.
        value_range: ``(vmin, vmax)`` of the colour bar, for values.
        label: The colour bar's label.
    """

    title: str
    image: np.ndarray
    colormap: Optional[str] = None
    value_range: Tuple[float, float] = (0.0, 1.0)
    label: str = ""


def display_scale(height: int, width: int) -> float:
    """The scale the sheets show an ``height x width`` image at: 1 unless the shorter side is under
    :data:`MIN_SIDE` (enlarged) or the longer over :data:`MAX_SIDE` (reduced; the longer side wins)."""
    return min(max(1.0, MIN_SIDE / min(height, width)), MAX_SIDE / max(height, width))


def stacked(height: int, width: int) -> bool:
    """Whether a sheet of ``height x width`` images stacks its panels in a column (wide images)."""
    return width / height > STACK_ASPECT


def sheet_size(height: int, width: int, colorbars: Sequence[bool]) -> Tuple[int, int]:
    """``(width, height)`` in pixels of a sheet of ``height x width`` images, one panel per entry of
    ``colorbars`` (whether that panel has a colour bar)."""
    scale = display_scale(height, width)
    panel_h, panel_w = round(height * scale), round(width * scale)
    widths = [panel_w + (COLORBAR if bar else 0) for bar in colorbars]
    if stacked(height, width):
        return 2 * MARGIN + max(widths), 2 * MARGIN + len(widths) * (TITLE + panel_h) + (len(widths) - 1) * GAP
    return 2 * MARGIN + sum(widths) + (len(widths) - 1) * GAP, 2 * MARGIN + TITLE + panel_h


def _figure(width_px: int, height_px: int):
    figure_module = require("matplotlib.figure", "drawing pictures")
    return figure_module.Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI)


def save_sheet(path: str, panels: Sequence[Panel]) -> Tuple[int, int]:
    """Draws ``panels`` (one image size) side by side, or stacked for wide images, into a PNG.

    Args:
        path: The ``.png`` to write (its folder must exist).
        panels: What to show, in order; value panels get a colour bar, non-finite values
            :data:`INVALID_COLOR`.

    Returns:
        tuple: The sheet's ``(width, height)`` in pixels (:func:`sheet_size`).

    Raises:
        ValueError: No panel, or panels of different sizes.
        igevpp.extras.MissingExtraError: matplotlib is not installed.
    """
    if not panels:
        raise ValueError("save_sheet: no panel to draw")
    height, width = panels[0].image.shape[:2]
    if any(p.image.shape[:2] != (height, width) for p in panels):
        raise ValueError(f"save_sheet: panels of different sizes: {[p.image.shape[:2] for p in panels]}")
    colormaps = require("matplotlib", "drawing pictures").colormaps
    colorbars = [p.colormap is not None for p in panels]
    sheet_w, sheet_h = sheet_size(height, width, colorbars)
    scale = display_scale(height, width)
    panel_h, panel_w = round(height * scale), round(width * scale)
    figure = _figure(sheet_w, sheet_h)
    x, y = MARGIN, MARGIN  # the top-left corner of the next panel's title band, from the top
    for panel, bar in zip(panels, colorbars):
        bottom = sheet_h - (y + TITLE + panel_h)
        axes = figure.add_axes((x / sheet_w, bottom / sheet_h, panel_w / sheet_w, panel_h / sheet_h))
        axes.set_axis_off()
        axes.set_title(panel.title, fontsize=9, loc="left")
        # nearest at whole-number enlargements keeps pixels sharp; antialiased when reducing
        interpolation = "nearest" if scale >= 1 else "antialiased"
        if bar:
            colormap = colormaps[panel.colormap].with_extremes(bad=INVALID_COLOR)
            values = np.ma.masked_invalid(np.asarray(panel.image, np.float64))
            low, high = panel.value_range
            shown = axes.imshow(values, cmap=colormap, vmin=low, vmax=high if high > low else low + 1e-6,
                                interpolation=interpolation, aspect="auto")
            bar_axes = figure.add_axes(((x + panel_w + 8) / sheet_w, bottom / sheet_h, COLORBAR_WIDTH / sheet_w,
                                        panel_h / sheet_h))
            colorbar = figure.colorbar(shown, cax=bar_axes)
            colorbar.ax.tick_params(labelsize=8)
            colorbar.set_label(panel.label, fontsize=8)
        else:
            axes.imshow(panel.image, interpolation=interpolation, aspect="auto")
        if stacked(height, width):
            y += TITLE + panel_h + GAP
        else:
            x += panel_w + (COLORBAR if bar else 0) + GAP
    figure.savefig(path, dpi=DPI)
    return sheet_w, sheet_h


def _finite_range(values: np.ndarray) -> Tuple[float, float]:
    finite = values[np.isfinite(values)]
    return (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)


def disparity_panel(disp: np.ndarray) -> Panel:
    """A disparity map with its colour bar over its value range (stated in the title).

    Args:
        disp: ``[H, W]`` disparities in pixels (non-finite: no value).
    """
    disp = np.asarray(disp, np.float64)
    low, high = _finite_range(disp)
    return Panel(f"disparity: {low:.2f} .. {high:.2f} px", disp, DISPARITY_COLORMAP, (low, high), "disparity (px)")


def error_panel(disp: np.ndarray, gt: np.ndarray, valid: np.ndarray, scores: Optional[dict] = None) -> Panel:
    """The absolute error ``|disp - gt|`` where ``valid`` (elsewhere :data:`INVALID_COLOR`), coloured from 0 to
    its 99th percentile (at least 1 px); ``scores`` (:func:`igevpp.metrics.stereo_metrics`) go in the title.

    Args:
        disp, gt: ``[H, W]`` prediction and ground truth.
        valid: ``[H, W]`` bool: the pixels that count.
        scores: Optional metrics of this pair (``epe``, ``bad2``) for the title.
    """
    error = np.where(valid, np.abs(np.asarray(disp, np.float64) - np.asarray(gt, np.float64)), np.nan)
    counted = error[np.isfinite(error)]
    top = max(float(np.percentile(counted, 99)), 1.0) if counted.size else 1.0
    title = "error |disparity - ground truth|"
    if scores is not None:
        title += f"\nEPE {scores['epe']:.3f} px, Bad-2 {scores['bad2']:.2f} %"
    return Panel(title, error, ERROR_COLORMAP, (0.0, top), "error (px)")


def pair_panels(left: np.ndarray, disp: np.ndarray, gt: Optional[np.ndarray] = None,
                valid: Optional[np.ndarray] = None, scores: Optional[dict] = None, name: Optional[str] = None) -> List[Panel]:
    """The sheet of one pair: the left image, the disparity and, with ground truth, the error map.

    Args:
        left: ``uint8`` ``[H, W, 3]``.
        disp: ``[H, W]`` predicted disparity.
        gt, valid: ``[H, W]`` ground truth and the pixels that count (both or neither).
        scores: This pair's metrics, for the error panel's title.
        name: The pair's name, in the left image's title.
    """
    panels = [Panel("left image" + (f": {name}" if name else ""), np.asarray(left)), disparity_panel(disp)]
    if gt is not None:
        panels.append(error_panel(disp, gt, valid, scores))
    return panels


def save_bench_chart(path: str, rows: Sequence[dict], title: str = "") -> Tuple[int, int]:
    """``igev bench --plot``: per op, case and pass, native's speed-up over the reference (log scale) and, where
    peak memory was measured (CUDA), native's peak memory over the reference's.

    Args:
        path: The image to write, in the format of its extension (:func:`chart_formats`).
        rows: :func:`igev_ext.bench.run_case` rows, drawn top to bottom; those without a speed-up (a side ran
            out of memory) show their note instead of a bar.
        title: Above the chart (the device, the date).

    Returns:
        tuple: The chart's ``(width, height)`` in pixels: 1200 wide, 150 plus 28 per row high.

    Raises:
        ValueError: No rows.
        igevpp.extras.MissingExtraError: matplotlib is not installed.
    """
    if not rows:
        raise ValueError("save_bench_chart: no benchmark rows to draw")
    patches = require("matplotlib.patches", "drawing pictures")
    ticker = require("matplotlib.ticker", "drawing pictures")
    width_px, height_px = 1200, 150 + 28 * len(rows)
    figure = _figure(width_px, height_px)
    speed, memory = figure.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": (3, 2)})
    positions = np.arange(len(rows))[::-1]  # the first row on top
    passes = list(dict.fromkeys(r["pass"] for r in rows))
    colors = dict(zip(passes, ("tab:blue", "tab:orange", "tab:green", "tab:red")))
    for axes, key, text in ((speed, "speedup", "{:.1f}x"), (memory, "memory_ratio", "{:.2f}")):
        for position, row in zip(positions, rows):
            if row.get(key) is not None:
                axes.barh(position, row[key], color=colors[row["pass"]], height=0.7)
                axes.annotate(text.format(row[key]), (row[key], position), xytext=(3, 0), textcoords="offset points",
                              va="center", fontsize=7)
            elif key == "speedup":
                axes.annotate(row.get("note") or "no result", (1.0, position), xytext=(3, 0),
                              textcoords="offset points", va="center", fontsize=7, color="tab:red")
        axes.axvline(1.0, color="black", linewidth=0.8)  # parity with the reference
        axes.grid(axis="x", alpha=0.3)
        axes.tick_params(labelsize=8)
    speedups = [r["speedup"] for r in rows if r.get("speedup") is not None]
    speed.set_xscale("log")
    speed.set_xlim(min(speedups + [1.0]) / 1.5, max(speedups + [1.0]) * 2.5)  # room for the labels
    speed.xaxis.set_major_formatter(ticker.FuncFormatter(lambda value, _: f"{value:g}x"))
    speed.set_xlabel("native speed-up over the reference (log scale; > 1: native is faster)", fontsize=8)
    speed.set_yticks(positions, [f"{r['op']} {r['case']} {r['pass']} ({r['dtype']})" for r in rows], fontsize=8)
    ratios = [r["memory_ratio"] for r in rows if r.get("memory_ratio") is not None]
    if ratios:
        memory.set_xlim(0, max(ratios + [1.0]) * 1.25)
        memory.set_xlabel("native peak memory / the reference's (< 1: native needs less)", fontsize=8)
    else:
        memory.set_xticks([])
        memory.text(0.5, 0.5, "peak memory is measured\non CUDA only", transform=memory.transAxes, ha="center",
                    va="center", fontsize=9, color="gray")
    figure.legend(handles=[patches.Patch(color=colors[p], label=p) for p in passes], loc="upper left",
                  ncols=len(passes), fontsize=8, frameon=False)
    figure.suptitle(title, fontsize=10)
    figure.subplots_adjust(left=0.26, right=0.98, top=1 - 45 / height_px, bottom=60 / height_px, wspace=0.04)
    figure.savefig(path, dpi=DPI)
    return width_px, height_px


def sheet_name(name: str) -> str:
    """The file name of a sample's sheet: its name (a path below the dataset root) without the image's
    extension, separators as ``_``, ``.png`` (``"TEST/A/0000/0006.png"`` -> ``"TEST_A_0000_0006.png"``)."""
    return os.path.splitext(name)[0].replace(os.sep, "_").replace("/", "_") + ".png"
