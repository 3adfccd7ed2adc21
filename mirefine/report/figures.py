"""The pictures of a run's page (:mod:`mirefine.report.page`): each view's crop of the photograph
with the outlines of the start, the refined pose and the ground truth, and the small inline SVG
plots (the loss per iteration, the per-object bars)."""
from __future__ import annotations

from html import escape

import numpy as np

from mirefine.viz.outlines import BLUE, GREEN, draw_outlines, projected_silhouette

START = (255, 150, 0)      # the descent's start (RGB); BLUE: the refined pose, GREEN: the ground truth
COLOURS = {"start": START, "refined": BLUE, "truth": GREEN}


def _box(vertices, K, T, image_size):
    """The projected model's pixel box ``(x0, y0, x1, y1)`` at ``T``, None where it is behind the camera."""
    cam = vertices @ T[:3, :3].T + T[:3, 3]
    if (cam[:, 2] <= 1e-6).any():
        return None
    u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
    v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
    w, h = image_size
    if u.max() < 0 or v.max() < 0 or u.min() >= w or v.min() >= h:
        return None
    return np.array([u.min(), v.min(), u.max(), v.max()])


def crop_square(vertices, K, poses: dict, image_size, margin: float = 0.35) -> tuple[int, int, int]:
    """``(x0, y0, side)``: the square that holds the model at the refined pose and the ground
    truth (and the start where it is no more than twice as far out), grown by ``margin``; the whole
    image's shorter side where none of them is in view."""
    focus = [b for k in ("refined", "truth") if poses.get(k) is not None
             for b in [_box(vertices, K, poses[k], image_size)] if b is not None]
    start = poses.get("start")
    boxes = list(focus)
    if start is not None:
        b = _box(vertices, K, start, image_size)
        if b is not None and (not focus or _side(_union(focus + [b])) <= 2 * _side(_union(focus))):
            boxes.append(b)
    w, h = image_size
    if not boxes:
        side = min(w, h)
        return (w - side) // 2, (h - side) // 2, side
    u = _union(boxes)
    side = int(np.ceil(_side(u) * (1 + 2 * margin))) + 4
    cx, cy = (u[0] + u[2]) / 2, (u[1] + u[3]) / 2
    return int(round(cx - side / 2)), int(round(cy - side / 2)), side


def _union(boxes):
    b = np.stack(boxes)
    return np.array([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])


def _side(b) -> float:
    return float(max(b[2] - b[0], b[3] - b[1], 8.0))


def view_thumbnail(rgb: np.ndarray, vertices, faces, K, poses: dict, size: int = 176,
                   box_vertices=None) -> np.ndarray:
    """``(size, size, 3)`` uint8: the photograph's crop around the object (:func:`crop_square`,
    edge-padded where it leaves the image) with the outline of each pose in ``poses``
    (``{"start" | "refined" | "truth": (4, 4) model-to-camera or None}``) in its colour of
    :data:`COLOURS`, the refined pose's drawn last (on top)."""
    import cv2

    K = np.asarray(K, np.float64)
    h, w = rgb.shape[:2]
    x0, y0, side = crop_square(np.asarray(box_vertices if box_vertices is not None else vertices, np.float64), K,
                               poses, (w, h))
    xa, ya, xb, yb = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if xb <= xa or yb <= ya:                     # the square left the image: show the whole of it
        x0, y0, side = 0, 0, max(w, h)
        xa, ya, xb, yb = 0, 0, w, h
    region = cv2.copyMakeBorder(np.ascontiguousarray(rgb[ya:yb, xa:xb]), ya - y0, y0 + side - yb, xa - x0,
                                x0 + side - xb, cv2.BORDER_REPLICATE)
    scale = size / side
    crop = cv2.resize(region, (size, size), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    layers = [(projected_silhouette(vertices, faces, K, poses[k], (size, size), (x0, y0), scale), COLOURS[k])
              for k in ("truth", "start", "refined") if poses.get(k) is not None]
    return draw_outlines(crop, layers, 1)


def sparkline(values, width: int = 180, height: int = 44) -> str:
    """An inline SVG line of ``values`` (the loss per iteration), with its first and last value as
    text; an empty string for fewer than two finite values."""
    v = np.array([np.nan if x is None else x for x in values], np.float64)
    k = np.flatnonzero(np.isfinite(v))
    if len(k) < 2:
        return ""
    lo, hi = float(v[k].min()), float(v[k].max())
    span = hi - lo if hi > lo else 1.0
    xs = 2 + (width - 4) * k / max(len(v) - 1, 1)
    ys = 2 + (height - 14) * (1 - (v[k] - lo) / span)
    path = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys))
    return (f'<svg class="spark" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
            f'role="img" aria-label="loss per iteration"><polyline fill="none" stroke="#3a6ff7" stroke-width="1.5" '
            f'points="{path}"/><text x="2" y="{height - 2}" font-size="10">{v[k[0]]:.4g}</text>'
            f'<text x="{width - 2}" y="{height - 2}" font-size="10" text-anchor="end">{v[k[-1]]:.4g} '
            f'({len(v)} it.)</text></svg>')


def bar_chart(rows: dict, series: tuple = ("start", "refined"), width: int = 640, height: int = 220,
              ylabel: str = "ADD(-S) success (%)") -> str:
    """An inline SVG bar chart: per label of ``rows`` (``{label: {series: value in [0, 100] or
    None}}``) one bar per series, in the outline colours (start orange, refined blue)."""
    colours = {"start": "#ff9600", "refined": "#285aff"}
    labels = list(rows)
    if not labels:
        return ""
    left, bottom, top = 40, 36, 10
    slot = (width - left - 10) / len(labels)
    bar = slot * 0.8 / len(series)
    out = [f'<svg class="bars" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
           f'aria-label="{escape(ylabel)} per object">']
    plot_h = height - bottom - top
    for tick in (0, 50, 100):
        y = top + plot_h * (1 - tick / 100)
        out.append(f'<line x1="{left}" x2="{width - 10}" y1="{y:.1f}" y2="{y:.1f}" stroke="#ddd"/>'
                   f'<text x="{left - 4}" y="{y + 4:.1f}" font-size="10" text-anchor="end">{tick}</text>')
    for i, label in enumerate(labels):
        x0 = left + i * slot + slot * 0.1
        for j, s in enumerate(series):
            value = rows[label].get(s)
            if value is None:
                continue
            h = plot_h * float(value) / 100
            out.append(f'<rect x="{x0 + j * bar:.1f}" y="{top + plot_h - h:.1f}" width="{bar - 1:.1f}" '
                       f'height="{h:.1f}" fill="{colours.get(s, "#888")}"><title>{escape(label)} {escape(s)}: '
                       f'{value:.1f}</title></rect>')
        out.append(f'<text x="{x0 + slot * 0.4:.1f}" y="{height - bottom + 14}" font-size="11" '
                   f'text-anchor="middle">{escape(label)}</text>')
    out.append(f'<text x="{left}" y="{height - 4}" font-size="11">{escape(ylabel)}: '
               + "".join(f'<tspan fill="{colours.get(s, "#888")}"> ■ {escape(s)}</tspan>' for s in series)
               + "</text></svg>")
    return "".join(out)
