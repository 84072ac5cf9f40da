"""``quadpend sweep report DIR``: DIR/report.md and its figures in DIR/figures (matplotlib, Agg).

One function per figure: distributions of max |θ2| and path RMSE per outer loop and factor level, success
rate per factor level, the swing-vs-tracking Pareto front with the paper's two controllers (the nominal
config/paper.yaml runs of PD-PD and MPC-PD) marked, and the Spearman rank correlation of each metric with
each Monte-Carlo factor. Monte-Carlo factors are binned into quartiles of their drawn values to give levels.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

from quadpend_control.experiments.spec import REPORTED_METRICS
from quadpend_control.experiments.store import ResultStore, read_plan
from quadpend_control.experiments.worker import run_layers
from quadpend_sim.bag.figures import file_stem
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config

SWING, TRACKING = REPORTED_METRICS
LABELS = {SWING: "max |θ2| (rad)", TRACKING: "path RMSE (m)", "pd": "PD-PD", "mpc": "MPC-PD"}
COLOURS = {"pd": "tab:orange", "mpc": "tab:blue"}
QUANTILE_BINS = 4


@dataclass
class Runs:
    """The result table as numpy columns."""

    columns: dict[str, np.ndarray]
    outers: list[str]
    grid_factors: list[str]
    mc_factors: list[str]

    def __len__(self) -> int:
        return len(self.columns["run_id"])

    def mask(self, outer: str) -> np.ndarray:
        return self.columns["outer"] == outer


def load_runs(directory: Path) -> Runs:
    plan = read_plan(directory)
    table = ResultStore(directory).table()
    columns = {}
    for name in table.column_names:
        values = table.column(name).to_pylist()
        if name in plan["grid_factors"] and values and isinstance(values[0], list):
            values = [str(v) for v in values]  # list-valued levels are labels
        numeric = all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values)
        if values and numeric and any(v is not None for v in values):
            columns[name] = np.array([np.nan if v is None else v for v in values], dtype=float)
        else:
            columns[name] = np.array(values, dtype=object)
    outers = [o for o in plan["outer"] if (columns["outer"] == o).any()] if len(table) else []
    return Runs(columns, outers, plan["grid_factors"], plan["monte_carlo_factors"])


def levels(runs: Runs, factor: str) -> tuple[list[str], np.ndarray]:
    """Level labels of ``factor`` and each run's level index (quartile bins for Monte-Carlo factors)."""
    values = runs.columns[factor]
    if factor in runs.mc_factors:
        edges = np.quantile(values.astype(float), np.linspace(0, 1, QUANTILE_BINS + 1))
        index = np.clip(np.searchsorted(edges, values.astype(float), side="right") - 1, 0, QUANTILE_BINS - 1)
        return [f"{edges[i]:.3g}–{edges[i + 1]:.3g}" for i in range(QUANTILE_BINS)], index
    labels = list(dict.fromkeys(str(v) for v in values))
    return labels, np.array([labels.index(str(v)) for v in values])


def _short(factor: str, factors: list[str] | None = None) -> str:
    """The factor's last key segment for a label, or its whole key when another of ``factors`` ends alike
    (``sim_node.noise.seed`` and ``sim_node.wind.seed``)."""
    short = factor.rsplit(".", 1)[-1]
    if factors is not None and sum(other.rsplit(".", 1)[-1] == short for other in factors) > 1:
        return factor
    return short


def figure_distributions(runs: Runs, factor: str | None, path: Path) -> None:
    """Box plots of max |θ2| and path RMSE per outer loop (and per level of ``factor``); ok runs only."""
    labels, index = levels(runs, factor) if factor else (["all runs"], np.zeros(len(runs), dtype=int))
    ok = runs.columns["status"] == "ok"
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.6 * len(labels) * len(runs.outers)), 3.6))
    width = 0.8 / max(len(runs.outers), 1)
    for ax, metric in zip(axes, (SWING, TRACKING), strict=True):
        for k, outer in enumerate(runs.outers):
            data, positions = [], []
            for level in range(len(labels)):
                chosen = ok & runs.mask(outer) & (index == level)
                values = runs.columns[metric][chosen].astype(float)
                data.append(values[np.isfinite(values)])
                positions.append(level + (k - (len(runs.outers) - 1) / 2) * width)
            parts = ax.boxplot(data, positions=positions, widths=width * 0.9, patch_artist=True)
            for box in parts["boxes"]:
                box.set_facecolor(COLOURS.get(outer, "grey"))
                box.set_alpha(0.6)
            ax.plot([], [], "s", color=COLOURS.get(outer, "grey"), label=LABELS.get(outer, outer))
        ax.set_xticks(range(len(labels)), labels, rotation=20 if len(labels) > 3 else 0, fontsize=8)
        ax.set_ylabel(LABELS[metric])
        ax.set_xlabel(factor or "")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def success_rates(runs: Runs, factor: str | None) -> tuple[list[str], dict[str, list[float]]]:
    labels, index = levels(runs, factor) if factor else (["all runs"], np.zeros(len(runs), dtype=int))
    rates = {}
    for outer in runs.outers:
        rates[outer] = []
        for level in range(len(labels)):
            chosen = runs.mask(outer) & (index == level)
            share = (runs.columns["status"][chosen] == "ok").mean() if chosen.any() else math.nan
            rates[outer].append(float(share))
    return labels, rates


def figure_success(runs: Runs, factors: list[str], path: Path) -> None:
    """Success rate (status ok) per factor level and outer loop, one panel per factor."""
    panels = factors or [None]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.4 * len(panels) + 1, 3.2), squeeze=False)
    for ax, factor in zip(axes[0], panels, strict=True):
        labels, rates = success_rates(runs, factor)
        width = 0.8 / max(len(runs.outers), 1)
        for k, outer in enumerate(runs.outers):
            x = np.arange(len(labels)) + (k - (len(runs.outers) - 1) / 2) * width
            ax.bar(x, np.array(rates[outer]) * 100, width, color=COLOURS.get(outer, "grey"),
                   label=LABELS.get(outer, outer))
        ax.set_xticks(range(len(labels)), labels, rotation=30, fontsize=7)
        ax.set_ylim(0, 105)
        ax.set_title(_short(factor, factors) if factor else "all runs", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].set_ylabel("success rate (%)")
    axes[0][0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats in both x and y (minimisation), sorted by x."""
    order = np.lexsort((y, x))
    front, best_y = [], math.inf
    for i in order:
        if y[i] < best_y:
            front.append(i)
            best_y = y[i]
    return np.array(front, dtype=int)


def paper_controllers() -> dict[str, dict[str, Any]]:
    """Metrics of the paper's two controllers on the nominal config/paper.yaml scenario."""
    layers = config.load_config()
    return {outer: run_layers(outer, layers).metrics for outer in ("pd", "mpc")}


def figure_pareto(runs: Runs, paper: dict[str, dict[str, Any]], path: Path) -> int:
    """Swing vs tracking of every ok run, the Pareto front of them all, the paper's controllers as stars."""
    ok = runs.columns["status"] == "ok"
    x_all, y_all = runs.columns[TRACKING].astype(float), runs.columns[SWING].astype(float)
    usable = ok & np.isfinite(x_all) & np.isfinite(y_all)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for outer in runs.outers:
        chosen = usable & runs.mask(outer)
        ax.scatter(x_all[chosen], y_all[chosen], s=12, alpha=0.6, color=COLOURS.get(outer, "grey"),
                   label=f"{LABELS.get(outer, outer)} runs")
    front = np.flatnonzero(usable)[pareto_front(x_all[usable], y_all[usable])] if usable.any() else []
    if len(front):
        ax.step(x_all[front], y_all[front], where="post", color="k", lw=1, label="Pareto front")
    for outer, metrics in paper.items():
        if metrics.get(TRACKING) is not None and metrics.get(SWING) is not None:
            ax.scatter([metrics[TRACKING]], [metrics[SWING]], marker="*", s=220, edgecolor="k",
                       color=COLOURS.get(outer, "grey"), zorder=5,
                       label=f"paper {LABELS.get(outer, outer)} (nominal)")
    ax.set_xlabel(LABELS[TRACKING])
    ax.set_ylabel(LABELS[SWING])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return len(front)


def sensitivity(runs: Runs, metrics: list[str]) -> dict[str, dict[tuple[str, str], float]]:
    """Spearman ρ of each metric with each Monte-Carlo factor, per outer loop (ok runs)."""
    out = {}
    ok = runs.columns["status"] == "ok"
    for outer in runs.outers:
        chosen = ok & runs.mask(outer)
        table = {}
        for metric in metrics:
            y = runs.columns[metric][chosen].astype(float)
            for factor in runs.mc_factors:
                x = runs.columns[factor][chosen].astype(float)
                finite = np.isfinite(x) & np.isfinite(y)
                if finite.sum() >= 3 and np.ptp(y[finite]) > 0:
                    table[(metric, factor)] = float(stats.spearmanr(x[finite], y[finite]).statistic)
                else:
                    table[(metric, factor)] = math.nan
        out[outer] = table
    return out


def figure_sensitivity(runs: Runs, table: dict[str, dict[tuple[str, str], float]], metrics: list[str],
                       path: Path) -> None:
    """Heat map of Spearman ρ (metric × Monte-Carlo factor), one panel per outer loop."""
    size = (3.0 + 2.2 * len(runs.outers), 0.5 * len(metrics) + 2)
    fig, axes = plt.subplots(1, len(runs.outers), figsize=size, squeeze=False)
    for ax, outer in zip(axes[0], runs.outers, strict=True):
        grid = np.array([[table[outer][(m, f)] for f in runs.mc_factors] for m in metrics])
        image = ax.imshow(grid, cmap="RdBu_r", vmin=-1, vmax=1)
        ax.set_xticks(range(len(runs.mc_factors)), [_short(f, runs.mc_factors) for f in runs.mc_factors],
                      rotation=30, fontsize=7)
        ax.set_yticks(range(len(metrics)), metrics if ax is axes[0][0] else [""] * len(metrics), fontsize=7)
        ax.set_title(LABELS.get(outer, outer), fontsize=9)
        for i in range(len(metrics)):
            for j in range(len(runs.mc_factors)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:+.2f}", ha="center", va="center", fontsize=6)
    fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label="Spearman ρ")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fmt(value: float, digits: int = 3) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _percentile(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else math.nan


def _summary_table(runs: Runs) -> list[str]:
    lines = ["| outer loop | runs | ok | diverged | error | success | max \\|θ2\\| median | p90 | max | "
             "path RMSE median (m) | p90 |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for outer in runs.outers:
        mask = runs.mask(outer)
        status = Counter(runs.columns["status"][mask])
        ok = mask & (runs.columns["status"] == "ok")
        swing = runs.columns[SWING][ok].astype(float)
        track = runs.columns[TRACKING][ok].astype(float)
        track = track[np.isfinite(track)]
        q = _percentile
        success = 100 * status["ok"] / max(int(mask.sum()), 1)
        lines.append(f"| {LABELS.get(outer, outer)} | {int(mask.sum())} | {status['ok']} | "
                     f"{status['diverged']} | {status['error']} | {success:.1f} % | "
                     f"{_fmt(q(swing, 50))} | {_fmt(q(swing, 90))} | {_fmt(q(swing, 100))} | "
                     f"{_fmt(q(track, 50))} | {_fmt(q(track, 90))} |")
    return lines


def write_report(directory: Path) -> Path:
    """Write DIR/report.md and DIR/figures/*.png; returns the report's path."""
    directory = Path(directory)
    runs = load_runs(directory)
    plan = read_plan(directory)
    missing = [name for name in (SWING, TRACKING) if name not in runs.columns]
    if missing and len(runs):
        raise ConfigError(f"{directory}: the runs hold no {' or '.join(map(repr, missing))} column (the spec's "
                          f"metrics left it out); the report plots {SWING} against {TRACKING}")
    figures = directory / "figures"
    figures.mkdir(exist_ok=True)
    factors = runs.grid_factors + runs.mc_factors
    lines = [f"# Sweep report: {plan['name']}", "",
             f"Spec `{plan['spec_path']}`, {len(runs)} runs in `{directory}`"
             f" (software {', '.join(sorted(set(runs.columns['software_version'])))}).", "",
             f"Regenerate with `quadpend sweep report {directory}`.", "", "## Outcome per outer loop", ""]
    lines += _summary_table(runs)
    reasons = Counter(r.split(" at t = ")[0].split(" = ")[0] for r, s in
                      zip(runs.columns["reason"], runs.columns["status"], strict=True) if s != "ok")
    if reasons:
        lines += ["", "Failure reasons (first limit crossed): " +
                  "; ".join(f"{reason} ({count})" for reason, count in reasons.most_common(5)) + "."]
    lines += ["", "## Distributions", "", "![all runs](figures/distribution_all.png)", ""]
    figure_distributions(runs, None, figures / "distribution_all.png")
    for factor in factors:
        name = f"distribution_{file_stem(factor)}.png"  # the whole key: distinct factors, distinct figures
        figure_distributions(runs, factor, figures / name)
        kind = " (Monte-Carlo, quartile bins)" if factor in runs.mc_factors else ""
        lines += [f"### {factor}{kind}", "",
                  f"![{factor}](figures/{name})", ""]
    figure_success(runs, factors, figures / "success_rate.png")
    lines += ["## Success rate per factor level", "", "![success rate](figures/success_rate.png)", ""]
    paper = paper_controllers()
    front = figure_pareto(runs, paper, figures / "pareto.png")
    lines += ["## Swing vs tracking", "",
              f"Every ok run; the black line is the Pareto front of all of them ({front} runs); "
              "the stars are "
              "the paper's two controllers on the nominal scenario (`quadpend headless --outer pd|mpc`).", "",
              "![Pareto front](figures/pareto.png)", ""]
    if runs.mc_factors:
        wanted = (SWING, TRACKING, "max_abs_theta1_rad", "max_abs_pitch_rad", "final_position_error_m")
        metrics = [m for m in wanted if m in runs.columns]
        table = sensitivity(runs, metrics)
        figure_sensitivity(runs, table, metrics, figures / "sensitivity.png")
        lines += ["## Sensitivity (Spearman rank correlation, ok runs)", "",
                  "![sensitivity](figures/sensitivity.png)", "",
                  "| outer loop | metric | " + " | ".join(_short(f, runs.mc_factors) for f in runs.mc_factors) + " |",
                  "|---|---|" + "---:|" * len(runs.mc_factors)]
        for outer in runs.outers:
            for metric in metrics:
                lines.append(f"| {LABELS.get(outer, outer)} | {metric} | " +
                             " | ".join(f"{table[outer][(metric, f)]:+.2f}" for f in runs.mc_factors) + " |")
    path = directory / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
