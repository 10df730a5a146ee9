"""Robustness maps and the summary of a sweep, from ``OUT/sweep.csv`` and ``OUT/sweep.json`` alone.

For each pair of swept axes (the sweep file's ``maps``, default every pair) one figure
``OUT/figures/map_<x>__<y>.png``: rows final error, max tracking error during the motion and time at
a torque limit; one column per mode, side by side, on a shared colour scale per row. A cell is the
worst (max) over the points that share its two values (other axes, e.g. noise seeds); a cell with a
failed point is marked ``failed``, one with an invalid run ``invalid``.

CLI: ``python -m gpc_bringup.sweep_figures OUT`` redraws the maps and ``OUT/sweep.md``.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from gpc_bringup.sweep import COLUMN_DEFINITIONS, SweepError, read_rows
from gpc_msgs_py.contract import EXIT_CONFIG_ERROR, EXIT_OK

MAP_METRICS: tuple[tuple[str, str, bool], ...] = (
    ("final_error_rad_max", "final error (rad)", True),
    ("track_max_rad", "max tracking error\nin motion (rad)", True),
    ("time_at_limit_s", "time at a torque\nlimit (s)", False),
)
"""(column, colour-bar label, log colour scale); each is the worst joint's (see ``COLUMN_DEFINITIONS``)."""
ANNOTATE_MAX_CELLS = 100


def _float(text: Any) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def load_results(out: Path, csv_path: Path | None = None) -> tuple[dict[str, Any], list[dict[str, str]]]:
    """The manifest ``OUT/sweep.json`` and the rows of ``OUT/sweep.csv`` (strings)."""
    try:
        manifest = json.loads((out / "sweep.json").read_text())
        rows = read_rows(csv_path or out / "sweep.csv")
    except (OSError, ValueError) as exc:
        raise SweepError(f"{out}: no readable sweep results ({exc})") from None
    return manifest, rows


def map_grid(rows: Sequence[Mapping[str, str]], x: str, x_values: Sequence[str], y: str | None,
             y_values: Sequence[str], mode: str, metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The map of ``metric`` over ``x`` (columns) and ``y`` (rows) for ``mode``.

    Returns ``(value, failed, invalid)``, each of shape ``(len(y_values), len(x_values))`` (one row
    when ``y`` is ``None``): the max of ``metric`` over the finished points of each cell (NaN when
    none), and the numbers of failed and of invalid points in it.
    """
    ny = len(y_values) if y is not None else 1
    value = np.full((ny, len(x_values)), np.nan)
    failed = np.zeros((ny, len(x_values)), dtype=int)
    invalid = np.zeros((ny, len(x_values)), dtype=int)
    xi = {v: i for i, v in enumerate(x_values)}
    yi = {v: i for i, v in enumerate(y_values)}
    for row in rows:
        if row["mode"] != mode or row[x] not in xi or (y is not None and row[y] not in yi):
            continue
        i, j = (yi[row[y]] if y is not None else 0), xi[row[x]]
        if row["error"]:
            failed[i, j] += 1
            continue
        if str(row["valid"]) == "0":
            invalid[i, j] += 1
        v = _float(row[metric])
        if math.isfinite(v):
            value[i, j] = v if not math.isfinite(value[i, j]) else max(value[i, j], v)
    return value, failed, invalid


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")


def _label(text: str) -> str:
    try:
        v = json.loads(text)
    except ValueError:
        return text
    if isinstance(v, list) and len(v) == 1:
        v = v[0]
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def plot_map(rows: Sequence[Mapping[str, str]], manifest: Mapping[str, Any], x: str, y: str | None, path: Path) -> Path:
    """Draw the map of the axes ``x`` and ``y`` for every mode into ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize

    axes_values: Mapping[str, list[str]] = manifest["axes"]
    modes = [m for m in manifest["modes"] if any(r["mode"] == m for r in rows)] or list(manifest["modes"])
    xv = axes_values[x]
    yv = axes_values[y] if y is not None else [""]
    others = [k for k, v in axes_values.items() if k not in (x, y) and len(v) > 1]
    fig, axs = plt.subplots(len(MAP_METRICS), len(modes), squeeze=False, layout="constrained",
                            figsize=(2.0 + 0.5 * max(len(xv), 6) * len(modes),
                                     0.8 + max(2.4, 0.8 + 0.32 * len(yv)) * len(MAP_METRICS)))
    for r, (metric, title, log) in enumerate(MAP_METRICS):
        grids = [map_grid(rows, x, xv, y, yv, m, metric) for m in modes]
        finite = np.concatenate([g[0][np.isfinite(g[0])] for g in grids])
        positive = finite[finite > 0]
        use_log = bool(log and positive.size and positive.max() > 10.0 * positive.min())
        if use_log:
            norm: Any = LogNorm(vmin=positive.min(), vmax=positive.max())
        else:
            lo = float(finite.min()) if finite.size else 0.0
            hi = float(finite.max()) if finite.size else 1.0
            lo = min(lo, 0.0) if not log else lo
            norm = Normalize(vmin=lo, vmax=hi if hi > lo else lo + (abs(lo) or 1.0))
        cmap = plt.get_cmap("viridis").with_extremes(bad="lightgrey")
        image = None
        for c, (mode, (value, failed, invalid)) in enumerate(zip(modes, grids)):
            ax = axs[r][c]
            shown = np.ma.masked_where(~(value > 0) if use_log else ~np.isfinite(value), value)
            image = ax.imshow(shown, origin="lower", aspect="auto", cmap=cmap, norm=norm, interpolation="nearest")
            ax.set_xticks(range(len(xv)), [_label(v) for v in xv], rotation=45 if len(xv) > 6 else 0, fontsize=8)
            ax.set_yticks(range(len(yv)), [_label(v) for v in yv], fontsize=8)
            if r == 0:
                ax.set_title(mode, fontsize=10)
            if r == len(MAP_METRICS) - 1:
                ax.set_xlabel(x, fontsize=9)
            if c == 0 and y is not None:
                ax.set_ylabel(y, fontsize=9)
            if value.size <= ANNOTATE_MAX_CELLS:
                for i in range(value.shape[0]):
                    for j in range(value.shape[1]):
                        v = value[i, j]
                        text = "" if not math.isfinite(v) else (f"{v:.1e}" if log else f"{v:.3g}")
                        if failed[i, j]:
                            text = "failed" if not text else text + "\nfailed"
                        elif invalid[i, j]:
                            text += "\ninvalid"
                        bright = math.isfinite(v) and (v > 0 or not use_log) and float(norm(v)) > 0.6
                        if text:
                            ax.text(j, i, text, ha="center", va="center", fontsize=6,
                                    color="black" if bright or not math.isfinite(v) else "white")
        if image is not None:
            bar = fig.colorbar(image, ax=list(axs[r]), shrink=0.9)
            bar.set_label(title, fontsize=8)
    worst = f" (worst over {', '.join(others)})" if others else ""
    fig.suptitle(f"{Path(manifest['sweep_file']).name}: {y + ' x ' if y else ''}{x}{worst}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(out: Path, csv_path: Path | None = None) -> list[Path]:
    """Draw every map of the sweep in ``out`` into ``out/figures/``; return the files."""
    manifest, rows = load_results(out, csv_path)
    paths = []
    for x, y in manifest["maps"]:
        name = f"map_{_slug(x)}" + (f"__{_slug(y)}" if y else "") + ".png"
        paths.append(plot_map(rows, manifest, x, y, out / "figures" / name))
    return paths


def _fmt(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v:.3g}"


def write_summary(out: Path, figures: Sequence[Path], *, wall_s: float | None = None,
                  csv_path: Path | None = None) -> Path:
    """Write ``out/sweep.md``: what ran, failures, the worst and best point per mode, the maps, the columns."""
    manifest, rows = load_results(out, csv_path)
    axes: Mapping[str, list[str]] = manifest["axes"]
    failed = [r for r in rows if r["error"]]
    invalid = [r for r in rows if not r["error"] and r["valid"] == "0"]
    grid = " x ".join([f"mode ({len(manifest['modes'])})"] * bool(manifest.get("mode_swept"))
                      + [f"`{k}` ({len(v)})" for k, v in axes.items()])
    md = [f"# Sweep {Path(manifest['sweep_file']).name}", "",
          f"{len(rows)} of {manifest['points']} points: {grid}; config {', '.join(Path(c).name for c in manifest['config'])}"
          + (f", {manifest['duration_s']:g} s simulated per point" if manifest.get("duration_s") else "") + ".",
          f"Engine: {manifest['engine']}" + (f"; {wall_s:.1f} s wall." if wall_s is not None else "."),
          f"Failed points: {len(failed)}; invalid runs: {len(invalid)}.", ""]
    for r in failed[:10]:
        md.append(f"- point {r['point']} ({r['mode']}, " + ", ".join(f"{k}={r[k]}" for k in axes) + f"): {r['error']}")
    for r in invalid[:10]:
        md.append(f"- point {r['point']} ({r['mode']}, " + ", ".join(f"{k}={r[k]}" for k in axes)
                  + f") invalid: {r['invalid_reasons']}")
    md += ["", "## Worst and best point per mode", "",
           "| mode | metric | best | at | worst | at |", "|---|---|---|---|---|---|"]
    for mode in manifest["modes"]:
        ok = [r for r in rows if r["mode"] == mode and not r["error"]]
        for metric, _title, _log in MAP_METRICS:
            vals = [(float(r[metric]), r) for r in ok if math.isfinite(_float(r[metric]))]
            if not vals:
                continue
            lo, hi = min(vals, key=lambda t: t[0]), max(vals, key=lambda t: t[0])
            at = lambda r: ", ".join(f"{k}={_label(r[k])}" for k in axes) or "-"  # noqa: E731
            md.append(f"| {mode} | `{metric}` | {_fmt(lo[0])} | {at(lo[1])} | {_fmt(hi[0])} | {at(hi[1])} |")
    md += ["", "## Maps", "",
           "Each cell is the worst (max) over the points sharing its two values; grey = no finished point.", ""]
    for f in figures:
        md += [f"![{f.stem}](figures/{f.name})", ""]
    md += ["## Columns of sweep.csv", "",
           "One row per point, in grid order; `pandas.read_csv(\"sweep.csv\")` loads it. Swept keys are spelled "
           "as in the sweep file; lists are JSON. Every column but `wall_s` and `worker` is the same, bit for "
           "bit, on any engine and number of workers.", ""]
    md += [f"- `{k}`: {v}" for k, v in COLUMN_DEFINITIONS.items()]
    path = out / "sweep.md"
    path.write_text("\n".join(md) + "\n")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gpc_bringup.sweep_figures OUT``: redraw the maps and the summary of a finished sweep."""
    p = argparse.ArgumentParser(prog="gpc_sweep_figures", description=main.__doc__)
    p.add_argument("out", type=Path, help="the sweep's --out directory")
    args = p.parse_args(argv)
    try:
        figs = write_figures(args.out)
        summary = write_summary(args.out, figs)
    except SweepError as exc:
        print(f"gpc_sweep_figures: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    print(f"{len(figs)} maps in {args.out / 'figures'}, summary {summary}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
