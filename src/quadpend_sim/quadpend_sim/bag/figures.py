"""One description of each analysis figure, drawn twice: a PNG (matplotlib, Agg canvas, no pyplot) for
report.md and an interactive plotly figure for report.html. Pure: no rclpy.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

_DPI = 100
#: matplotlib's tab10 colours by name, so that both renderers draw the same colour.
COLORS = {
    "blue": "#1f77b4", "orange": "#ff7f0e", "green": "#2ca02c", "red": "#d62728", "purple": "#9467bd",
    "brown": "#8c564b", "gray": "#7f7f7f",
}
_MPL_DASH = {"solid": "-", "dash": "--", "dot": ":"}


@dataclass(frozen=True)
class Curve:
    x: np.ndarray
    y: np.ndarray
    label: str | None = None
    color: str = "blue"  # a key of COLORS
    dash: str = "solid"  # solid | dash | dot
    width: float = 1.5
    markers: bool = False
    alpha: float = 1.0


@dataclass(frozen=True)
class HLine:
    y: float
    label: str | None
    color: str = "red"
    dash: str = "dash"


@dataclass(frozen=True)
class FigureSpec:
    """A figure: ``name`` is the file stem suffix (``<run>_<name>.png``)."""

    name: str
    title: str
    xlabel: str
    ylabel: str
    curves: tuple[Curve, ...]
    hlines: tuple[HLine, ...] = ()
    equal_aspect: bool = False
    size_in: tuple[float, float] = (7.0, 3.6)
    legend_loc: str = "best"


def file_stem(name: str) -> str:
    """``name`` (a run's label, a sweep factor's key) as a figure's file name: runs of other characters than
    letters, digits, ``_ . -`` become one ``_`` (``mpc_node.input_weights[1]`` -> ``mpc_node.input_weights_1``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "run"


def render_png(spec: FigureSpec, path: Path) -> Path:
    figure = Figure(figsize=spec.size_in, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    for c in spec.curves:
        ax.plot(c.x, c.y, _MPL_DASH[c.dash], color=COLORS[c.color], lw=c.width * (0.55 if c.markers else 1),
                alpha=c.alpha, label=c.label, marker="." if c.markers else None)
    for h in spec.hlines:
        ax.axhline(h.y, color=COLORS[h.color], ls=_MPL_DASH[h.dash], label=h.label)
    ax.set(xlabel=spec.xlabel, ylabel=spec.ylabel, title=spec.title)
    if spec.equal_aspect:
        ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    if any(c.label for c in spec.curves) or any(h.label for h in spec.hlines):
        ax.legend(loc=spec.legend_loc)
    figure.savefig(path)
    return path


def render_plotly(spec: FigureSpec):
    """The same figure as a zoomable plotly figure (SVG traces: they render without WebGL)."""
    import plotly.graph_objects as go

    figure = go.Figure()
    for c in spec.curves:
        figure.add_trace(go.Scatter(
            x=np.asarray(c.x, dtype=float), y=np.asarray(c.y, dtype=float), name=c.label or "",
            showlegend=c.label is not None, mode="lines+markers" if c.markers else "lines", opacity=c.alpha,
            line={"color": COLORS[c.color], "dash": c.dash, "width": c.width},
            marker={"size": 3} if c.markers else None))
    for h in spec.hlines:
        figure.add_hline(y=h.y, line={"color": COLORS[h.color], "dash": h.dash, "width": 1},
                         annotation_text=h.label or None, annotation_position="top left")
    figure.update_layout(title=spec.title, xaxis_title=spec.xlabel, yaxis_title=spec.ylabel,
                         template="plotly_white", height=int(spec.size_in[1] * 110) + 60,
                         margin={"l": 60, "r": 20, "t": 50, "b": 50}, legend={"orientation": "h", "y": -0.25})
    if spec.equal_aspect:
        figure.update_yaxes(scaleanchor="x", scaleratio=1)
    return figure
