"""Results files and the HTML report of an evaluation.

``DIR/results.json``: one object per run (the ``fsd sim`` summary without the trace, plus the run's identity,
sweep values and error text). ``DIR/results.csv``: the same rows flattened (``latency.NODE.p50_ms``,
``sweep.KEY``, lists joined with ``;``). ``DIR/report.html`` with PNG plots in ``DIR/plots/`` (matplotlib's
Agg canvas, no pyplot state):

* ``RUN_map.png``: the run's trajectory on the track map coloured by speed, cones in their colours;
* ``RUN_speed.png``: the run's speed against the limit speed profile (the quasi-steady-state limit of the car:
  on closed tracks along the minimum-curvature raceline, else along the centreline, from and to standstill),
  over the distance along the centreline;
* ``lap_times.png``: each run's lap times (bars) and the limit lap time (marker);
* ``latency.png``: per-stage latency, p50 and p99 over the runs (box plots of the per-run values).

The report reads only the results folder and the track files the rows name, so it can be rebuilt from a
folder (:func:`write_report` with ``rows=None``).
"""

from __future__ import annotations

import csv
import html
import json
import logging
import math
import shutil
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.msgs import ConeColor

__all__ = [
    "LimitProfile",
    "aggregate",
    "clear_outputs",
    "flatten_row",
    "limit_profile",
    "load_results",
    "plot_lap_times",
    "plot_latency",
    "plot_run_map",
    "plot_run_speed",
    "read_trace",
    "write_report",
    "write_results",
]

log = logging.getLogger(__name__)

CONE_STYLE = {
    ConeColor.BLUE: ("#1f4fd1", 14),
    ConeColor.YELLOW: ("#e8c300", 14),
    ConeColor.ORANGE: ("#ff7f0e", 14),
    ConeColor.BIG_ORANGE: ("#d9480f", 30),
    ConeColor.UNKNOWN: ("#888888", 14),
}
_FIRST_COLUMNS = [
    "run_id", "track_id", "track_kind", "mission", "seed", "perception", "ok", "status", "completed", "error",
    "laps", "lap_times_s", "best_lap_s", "timed_lap_s", "total_time_s", "limit_lap_time_s", "lap_time_ratio",
    "cones_hit", "off_course", "penalty_s", "stopped_in_zone", "dnf_reason", "final_as_state", "pose_rmse_m",
    "odom_drift_lap_m", "map_rmse_m", "map_cones", "map_duplicates", "map_missing", "sim_time_s", "wall_time_s",
    "realtime_factor", "eval_wall_s",
]
_LAST_COLUMNS = ["track_file", "trace_file"]


# ----------------------------------------------------------------------------------------- result files
def _cell(v: Any) -> Any:
    if isinstance(v, list | tuple):
        return ";".join(":".join(str(x) for x in e) if isinstance(e, list | tuple) else str(e) for e in v)
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)
    return "" if v is None else v


def flatten_row(row: dict[str, Any]) -> dict[str, Any]:
    """A result row as flat CSV cells.

    ``latency_ms: {node: {p50_ms, p99_ms}}`` -> ``latency.node.p50_ms`` ...; ``sweep: {key: v}`` ->
    ``sweep.key``; other dicts -> ``key.sub``; lists -> ``;``-joined (pairs as ``a:b``); None -> ''.

    Args:
        row: one row of ``results.json``.

    Returns:
        ``{column: cell}``.
    """
    out: dict[str, Any] = {}
    for k, v in row.items():
        if k.startswith("_"):
            continue
        if k == "latency_ms" and isinstance(v, dict):
            for node, stats in sorted(v.items()):
                for q, val in (stats or {}).items():
                    out[f"latency.{node}.{q}"] = _cell(val)
        elif k == "sweep" and isinstance(v, dict):
            for sk, sv in v.items():
                out[f"sweep.{sk}"] = _cell(sv)
        elif isinstance(v, dict):
            for sk, sv in v.items():
                out[f"{k}.{sk}"] = _cell(sv)
        else:
            out[k] = _cell(v)
    return out


def _columns(flat: Sequence[dict[str, Any]]) -> list[str]:
    keys: set[str] = set().union(*(f.keys() for f in flat)) if flat else set()
    first = [c for c in _FIRST_COLUMNS if c in keys]
    sweep = sorted(k for k in keys if k.startswith("sweep."))
    lat = sorted(k for k in keys if k.startswith("latency."))
    last = [c for c in _LAST_COLUMNS if c in keys]
    rest = sorted(keys - set(first) - set(sweep) - set(lat) - set(last))
    return first + sweep + rest + lat + last


def write_results(rows: Sequence[dict[str, Any]], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``results.json`` (a list of rows) and ``results.csv`` (flattened, one line per run).

    Args:
        rows: the rows, in run order.
        out_dir: the evaluation folder.

    Returns:
        (csv path, json path).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    jpath = out / "results.json"
    jpath.write_text(json.dumps(clean, indent=1) + "\n")
    flat = [flatten_row(r) for r in clean]
    cols = _columns(flat)
    cpath = out / "results.csv"
    with open(cpath, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, restval="")
        w.writeheader()
        for f in flat:
            w.writerow(f)
    return cpath, jpath


def load_results(out_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of ``DIR/results.json``.

    Raises:
        FileNotFoundError: the folder has no results.json.
        ValueError: results.json is not a list of row objects.
    """
    path = Path(out_dir) / "results.json"
    if not path.is_file():
        raise FileNotFoundError(f"{out_dir}: no results.json (not an evaluation folder?)")
    try:
        rows = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "run_id" in r for r in rows):
        raise ValueError(f"{path}: expected a list of run rows with a run_id each")
    return rows


def read_trace(path: str | Path) -> np.ndarray:
    """A trace CSV (``t,x,y,yaw,v,steer``) as an (N, 6) float array (N may be 0)."""
    arr = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return arr.reshape(-1, 6) if arr.size else np.zeros((0, 6))


# ------------------------------------------------------------------------------------------ aggregates
def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else None


def _mean(vals: Sequence[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return round(statistics.fmean(xs), 4) if xs else None


def aggregate(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate numbers of a set of runs.

    Returns:
        ``runs, errors`` (runs without a summary), ``completed, completion_rate, cones_hit, off_course,
        penalty_s`` (sums), ``mean_lap_time_ratio, mean_total_time_s, mean_best_lap_s`` (over completed
        runs), ``mean_pose_rmse_m, mean_map_rmse_m``, and ``latency_p99_ms: {node: median over runs}``.
    """
    n = len(rows)
    done = [r for r in rows if r.get("completed")]
    lat: dict[str, list[float]] = {}
    for r in rows:
        for node, st in (r.get("latency_ms") or {}).items():
            v = _num((st or {}).get("p99_ms"))
            if v is not None:
                lat.setdefault(node, []).append(v)
    return {
        "runs": n,
        "errors": sum(1 for r in rows if not r.get("ok", True)),
        "completed": len(done),
        "completion_rate": round(len(done) / n, 4) if n else None,
        "cones_hit": sum(int(_num(r.get("cones_hit")) or 0) for r in rows),
        "off_course": sum(int(_num(r.get("off_course")) or 0) for r in rows),
        "penalty_s": round(sum(_num(r.get("penalty_s")) or 0.0 for r in rows), 3),
        "mean_lap_time_ratio": _mean([_num(r.get("lap_time_ratio")) for r in done]),
        "mean_total_time_s": _mean([_num(r.get("total_time_s")) for r in done]),
        "mean_best_lap_s": _mean([_num(r.get("best_lap_s")) for r in done]),
        "mean_pose_rmse_m": _mean([_num(r.get("pose_rmse_m")) for r in rows]),
        "mean_map_rmse_m": _mean([_num(r.get("map_rmse_m")) for r in rows]),
        "latency_p99_ms": {k: round(statistics.median(v), 3) for k, v in sorted(lat.items())},
    }


# -------------------------------------------------------------------------------------- limit profile
@dataclass(frozen=True, slots=True)
class LimitProfile:
    """The limit speed along a track, over the distance along its centreline.

    Attributes:
        s_m: (K,) distance along the centreline [m], increasing (closed: within one lap from the start line).
        v_mps: (K,) limit speed [m/s].
        period_m: lap length of a closed track (0 for open layouts).
        source: 'raceline' (closed) or 'centreline'.
    """

    s_m: np.ndarray
    v_mps: np.ndarray
    period_m: float
    source: str


def limit_profile(track: Any, vehicle: Any) -> LimitProfile | None:
    """The quasi-steady-state limit speed profile of ``vehicle`` on ``track``.

    Closed tracks: the minimum-curvature raceline driven at full grip (as ``qss_lap_time``), each raceline
    point placed at its projection onto the centreline. Acceleration and skidpad: the centreline from
    standstill at staging to standstill at its end.

    Args:
        track: an :class:`autonomy.sim.track.Track`.
        vehicle: ``settings.vehicle``.

    Returns:
        The profile, or None when the planner's limit functions are unavailable or fail on this layout.
    """
    try:
        from autonomy.planning.geometry import arc_length, discrete_curvature
        from autonomy.planning.speed_profile import SpeedLimits, speed_profile
    except ImportError:
        return None
    try:
        limits = SpeedLimits.from_vehicle(vehicle)
        if track.kind == "closed":
            from autonomy.planning.params import RacelineParams
            from autonomy.planning.raceline import min_curvature_raceline

            line = min_curvature_raceline(np.asarray(track.left, float), np.asarray(track.right, float), vehicle,
                                          RacelineParams(ds_m=1.0))
            s = arc_length(line.xy, closed=True)
            v = speed_profile(s, discrete_curvature(line.xy, closed=True), limits, closed=True)
            s_c, _ = track.project(line.xy)
            order = np.argsort(s_c)
            return LimitProfile(np.asarray(s_c)[order], np.asarray(v)[order], float(track.length_m), "raceline")
        s = np.asarray(track.s_m, float)
        v = speed_profile(s, np.asarray(track.curvature, float), limits, v_start=0.0, v_end=0.0)
        return LimitProfile(s, np.asarray(v), 0.0, "centreline")
    except Exception:  # a layout the limit functions cannot handle is plotted without a limit
        log.warning("no limit speed profile for %s", getattr(track, "name", "?"), exc_info=True)
        return None


def _profile_time(limit: LimitProfile, s0_m: float, s1_m: float) -> float:
    """Time to drive an open limit profile from ``s0_m`` to ``s1_m`` [s] (constant acceleration per segment)."""
    s = np.asarray(limit.s_m, float)
    v = np.asarray(limit.v_mps, float)
    keep = (s >= s0_m) & (s <= s1_m)
    ss = np.concatenate([[s0_m], s[keep], [s1_m]])
    vv = np.interp(ss, s, v)
    vm = np.maximum(0.5 * (vv[1:] + vv[:-1]), 1e-3)
    return float(np.sum(np.diff(ss) / vm))


def _distance_along(track: Any, xy: np.ndarray) -> np.ndarray:
    """Distance along the centreline of each trace point [m] (closed: unwrapped over laps, 0 at the start
    line; open: distance driven from staging)."""
    if len(xy) == 0:
        return np.zeros(0)
    if track.kind == "closed":
        period = float(track.length_m)
        s, _ = track.project(xy)
        s = np.unwrap(np.asarray(s, float), period=period)
        if s[0] > 0.5 * period:
            s = s - period
        return s
    step = np.hypot(*np.diff(xy, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(step)])


# ---------------------------------------------------------------------------------------------- plots
def _figure(w: float, h: float, margins: tuple[float, float, float, float] | None = None) -> Any:
    """A figure on matplotlib's Agg canvas (no pyplot); ``margins`` (left, right, bottom, top) fix the layout
    (cheaper than the constrained layout engine, used when they are None)."""
    from matplotlib.figure import Figure

    if margins is None:
        return Figure(figsize=(w, h), dpi=90, layout="constrained")
    fig = Figure(figsize=(w, h), dpi=90)
    left, right, bottom, top = margins
    fig.subplots_adjust(left=left, right=right, bottom=bottom, top=top)
    return fig


def plot_run_map(row: dict[str, Any], track: Any, trace: np.ndarray, path: str | Path) -> Path:
    """The run's trajectory on the track map, coloured by speed, with the cones in their colours.

    Args:
        row: the run's result row (title).
        track: the layout.
        trace: (N, 6) trace (:func:`read_trace`).
        path: PNG to write.

    Returns:
        ``path``.
    """
    from matplotlib.collections import LineCollection

    fig = _figure(7.0, 6.0, (0.11, 0.97, 0.09, 0.94))
    ax = fig.add_subplot()
    for edge in (track.left, track.right):
        e = np.asarray(edge, float)
        if len(e):
            closed = track.kind == "closed"
            e = np.vstack([e, e[:1]]) if closed else e
            ax.plot(e[:, 0], e[:, 1], color="#cccccc", lw=0.8, zorder=1)
    cones = np.asarray(track.cones_xy, float)
    colors = np.asarray(track.colors)
    for c, (col, size) in CONE_STYLE.items():
        m = colors == int(c)
        if m.any():
            ax.scatter(cones[m, 0], cones[m, 1], s=size, c=col, edgecolors="k", linewidths=0.3, zorder=3,
                       label=c.name.lower())
    if len(trace) >= 2:
        pts = trace[:, 1:3]
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(list(segs), cmap="viridis", linewidths=1.8, zorder=2)
        lc.set_array(0.5 * (trace[:-1, 4] + trace[1:, 4]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="speed [m/s]", shrink=0.8)
        ax.plot(pts[0, 0], pts[0, 1], marker="o", color="k", ms=5, zorder=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{row.get('run_id')}: {row.get('status')}", fontsize=9)
    ax.legend(loc="best", fontsize=7, markerscale=0.8)
    fig.savefig(path)
    return Path(path)


def plot_run_speed(row: dict[str, Any], track: Any, trace: np.ndarray, limit: LimitProfile | None,
                   path: str | Path) -> Path:
    """The run's speed against the limit speed profile over the distance along the centreline.

    Args:
        row: the run's result row (title, limit lap time and ratio).
        track: the layout.
        trace: (N, 6) trace.
        limit: the limit profile (None: only the run's speed, with the limit lap time as text).
        path: PNG to write.

    Returns:
        ``path``.
    """
    fig = _figure(10.0, 3.6, (0.07, 0.98, 0.14, 0.9))
    ax = fig.add_subplot()
    s = _distance_along(track, trace[:, 1:3]) if len(trace) else np.zeros(0)
    if len(s):
        ax.plot(s, trace[:, 4], color="#1f77b4", lw=1.2, label="run")
    if limit is not None and len(limit.s_m):
        if limit.period_m > 0.0 and len(s):
            first = int(math.floor(min(float(s.min()), 0.0) / limit.period_m))
            last = int(math.ceil(float(s.max()) / limit.period_m))
            s_loop = np.append(limit.s_m, limit.s_m[0] + limit.period_m)
            v_loop = np.append(limit.v_mps, limit.v_mps[0])
            for k in range(first, last):
                ax.plot(s_loop + k * limit.period_m, v_loop, color="#d62728", lw=1.0, alpha=0.8,
                        label="limit (QSS, raceline)" if k == first else None)
        else:
            ax.plot(limit.s_m, limit.v_mps, color="#d62728", lw=1.0, alpha=0.8, label=f"limit (QSS, {limit.source})")
    if len(s):
        ax.set_xlim(float(s.min()) - 2.0, float(s.max()) + 2.0)
    ratio = row.get("lap_time_ratio")
    lim_t = row.get("limit_lap_time_s")
    if isinstance(lim_t, int | float):
        text = f"limit lap {lim_t:.2f} s"
    elif limit is not None and track.kind == "acceleration" and track.finish_s_m > track.start_s_m:
        text = f"limit start to finish {_profile_time(limit, track.start_s_m, track.finish_s_m):.2f} s"
    else:
        text = "limit lap n/a"
    if isinstance(ratio, int | float):
        text += f", lap / limit {ratio:.3f}"
    ax.text(0.01, 0.97, text, transform=ax.transAxes, va="top", fontsize=8)
    ax.set_xlabel("distance along the centreline [m]")
    ax.set_ylabel("speed [m/s]")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{row.get('run_id')}: speed", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)
    fig.savefig(path)
    return Path(path)


def plot_lap_times(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Each run's lap times as bars (laps side by side), with its limit lap time as a marker."""
    runs = [r for r in rows if r.get("lap_times_s")] or list(rows)
    longest = max((len(str(r.get("run_id"))) for r in runs), default=10)
    fig = _figure(max(6.0, min(0.45 * len(runs) + 2.0, 40.0)), 3.0 + 0.055 * longest)
    ax = fig.add_subplot()
    max_laps = max((len(r.get("lap_times_s") or []) for r in runs), default=0)
    width = 0.8 / max(max_laps, 1)
    x = np.arange(len(runs))
    for lap in range(max_laps):
        vals = [(r.get("lap_times_s") or [])[lap] if lap < len(r.get("lap_times_s") or []) else np.nan for r in runs]
        ax.bar(x - 0.4 + width * (lap + 0.5), vals, width=width, color=f"C{lap % 10}",
               label=f"lap {lap + 1}" if max_laps <= 10 else None)
    lim = [_num(r.get("limit_lap_time_s")) for r in runs]
    if any(v is not None for v in lim):
        ax.scatter(x, [np.nan if v is None else v for v in lim], marker="_", s=400, c="k", zorder=3,
                   label="limit lap")
    ax.set_xticks(x, [str(r.get("run_id")) for r in runs], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("lap time [s]")
    ax.set_title("lap times", fontsize=10)
    if max_laps or any(v is not None for v in lim):
        ax.legend(fontsize=7, ncol=min(max_laps + 1, 6))
    ax.grid(axis="y", alpha=0.3)
    fig.savefig(path)
    return Path(path)


def plot_latency(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Per-stage latency: box plots over the runs of each node's p50 and p99 [ms]."""
    p50: dict[str, list[float]] = {}
    p99: dict[str, list[float]] = {}
    for r in rows:
        for node, st in (r.get("latency_ms") or {}).items():
            a, b = _num((st or {}).get("p50_ms")), _num((st or {}).get("p99_ms"))
            if a is not None:
                p50.setdefault(node, []).append(a)
            if b is not None:
                p99.setdefault(node, []).append(b)
    nodes = sorted(set(p50) | set(p99))
    fig = _figure(max(6.0, 1.1 * len(nodes) + 2.0), 4.0)
    ax = fig.add_subplot()
    if nodes:
        x = np.arange(len(nodes), dtype=float)
        for data, off, col, name in ((p50, -0.18, "#1f77b4", "p50"), (p99, 0.18, "#d62728", "p99")):
            have = [i for i, n in enumerate(nodes) if data.get(n)]
            bp = ax.boxplot([data[nodes[i]] for i in have], positions=x[have] + off, widths=0.3,
                            patch_artist=True, manage_ticks=False)
            for b in bp["boxes"]:
                b.set_facecolor(col)
                b.set_alpha(0.5)
            ax.plot([], [], color=col, lw=6, alpha=0.5, label=name)
        ax.set_xticks(x, nodes, rotation=30, ha="right", fontsize=8)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no latency data", transform=ax.transAxes, ha="center")
    ax.set_ylabel("step latency [ms]")
    ax.set_title("per-stage latency over the runs", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.savefig(path)
    return Path(path)


# --------------------------------------------------------------------------------------------- report
def _fmt(v: Any, nd: int = 3) -> str:
    if v is None or v == "":
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    if isinstance(v, list):
        return ", ".join(_fmt(x, 2) for x in v)
    return str(v)


def _table(header: Sequence[str], body: Sequence[Sequence[Any]], classes: Sequence[str] | None = None) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    lines = []
    for i, r in enumerate(body):
        cls = f' class="{classes[i]}"' if classes and classes[i] else ""
        lines.append(f"<tr{cls}>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(lines)}</tbody></table>"


_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:0.5em 0 1.5em}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#f0f0f0} td:first-child{text-align:left}
tr.fail td{background:#fde2e2} tr.dnf td{background:#fff4d6}
img{max-width:100%} .run{margin-bottom:2em} .err{color:#b00;font-family:monospace;text-align:left}
"""


def _group_key(r: dict[str, Any]) -> tuple[str, str, str]:
    sweep = ", ".join(f"{k}={v}" for k, v in (r.get("sweep") or {}).items())
    return str(r.get("track_id")), str(r.get("mission")), sweep


def _clear(folder: Path, pattern: str) -> None:
    if folder.is_dir():
        for f in folder.glob(pattern):
            f.unlink(missing_ok=True)


@dataclass(frozen=True, slots=True)
class _PlotJob:
    """The two plots of one run (picklable, for a worker process)."""

    row: dict[str, Any]
    track: Any
    trace_path: str
    limit: LimitProfile | None
    map_png: str
    speed_png: str


def _plot_run(job: _PlotJob) -> str:
    """Draw one run's map and speed plots; returns its run id."""
    trace = read_trace(job.trace_path)
    plot_run_map(job.row, job.track, trace, job.map_png)
    plot_run_speed(job.row, job.track, trace, job.limit, job.speed_png)
    return str(job.row["run_id"])


def _plot_all(jobs: Sequence[_PlotJob], processes: int) -> None:
    """Run the plot jobs, in ``processes`` worker processes when that pays (several runs, several CPUs)."""
    if processes <= 1 or len(jobs) < 4:
        for j in jobs:
            _plot_run(j)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(processes, len(jobs)), mp_context=mp.get_context("forkserver")) as pool:
        for _ in pool.map(_plot_run, jobs, chunksize=max(1, len(jobs) // (4 * processes))):
            pass


def write_report(
    out_dir: str | Path,
    rows: Sequence[dict[str, Any]] | None = None,
    settings: Any = None,
    meta: dict[str, Any] | None = None,
    jobs: int = 1,
) -> Path:
    """Plot every run and write ``report.html`` (PNGs in ``plots/``).

    Args:
        out_dir: the evaluation folder (with ``traces/`` from the runs).
        rows: the rows (None: read ``results.json``).
        settings: the base settings (the limit profile's vehicle; a row's sweep is applied on top when it
            changes ``vehicle.*``); None: ``load_settings()``.
        meta: what was evaluated (shown at the top).
        jobs: processes for the per-run plots.

    Returns:
        The report's path.
    """
    from autonomy.config import load_settings
    from autonomy.sim.track import load_track

    out = Path(out_dir)
    rows = list(rows) if rows is not None else load_results(out)
    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    _clear(plots, "*.png")
    base = settings if settings is not None else load_settings()
    tracks: dict[str, Any] = {}
    limits: dict[tuple[str, str], LimitProfile | None] = {}
    sections: list[str] = []
    plot_jobs: list[_PlotJob] = []
    for r in rows:
        rid = str(r["run_id"])
        parts = [f'<div class="run"><h3 id="{html.escape(rid)}">{html.escape(rid)}</h3>']
        trace_path = out / str(r.get("trace_file") or f"traces/{rid}.csv")
        if not r.get("ok", True):
            parts.append(f'<p class="err">{html.escape(str(r.get("status")))}: {html.escape(str(r.get("error")))}</p>')
        if r.get("warnings"):
            items = "".join(f"<li>{html.escape(str(w))}</li>" for w in r["warnings"])
            parts.append(f"<details><summary>{int(r.get('warning_count') or len(r['warnings']))} warning(s) logged"
                         f"</summary><ul class=\"err\">{items}</ul></details>")
        tfile = str(r.get("track_file") or "")
        if tfile not in tracks:
            try:
                tracks[tfile] = load_track(tfile)
            except (OSError, ValueError) as exc:
                log.warning("report: cannot load track %s: %s", tfile, exc)
                tracks[tfile] = None
        track = tracks[tfile]
        if track is not None and trace_path.is_file():
            veh_changes = {k: v for k, v in (r.get("sweep") or {}).items() if k.startswith("vehicle.")}
            lkey = (tfile, json.dumps(veh_changes, sort_keys=True))
            if lkey not in limits:
                vehicle = (base.updated(veh_changes) if veh_changes else base).vehicle
                limits[lkey] = limit_profile(track, vehicle)
            plot_jobs.append(_PlotJob(dict(r), track, str(trace_path), limits[lkey], str(plots / f"{rid}_map.png"),
                                      str(plots / f"{rid}_speed.png")))
            parts.append(f'<img src="plots/{html.escape(rid)}_map.png" alt="trajectory of {html.escape(rid)}">')
            parts.append(f'<img src="plots/{html.escape(rid)}_speed.png" alt="speed of {html.escape(rid)}">')
        elif r.get("ok", True):
            parts.append("<p>no trace</p>")
        parts.append("</div>")
        sections.append("".join(parts))
    _plot_all(plot_jobs, jobs)
    plot_lap_times(rows, plots / "lap_times.png")
    plot_latency(rows, plots / "latency.png")

    agg_rows = []
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(_group_key(r), []).append(r)
    for (tid, mission, sweep), rs in [(("all", "", ""), rows), *groups.items()]:
        a = aggregate(rs)
        agg_rows.append([html.escape(tid), html.escape(mission), html.escape(sweep), a["runs"], a["errors"],
                         _fmt(a["completion_rate"], 2), a["cones_hit"], a["off_course"], _fmt(a["penalty_s"], 1),
                         _fmt(a["mean_best_lap_s"]), _fmt(a["mean_total_time_s"]), _fmt(a["mean_lap_time_ratio"]),
                         _fmt(a["mean_pose_rmse_m"]), _fmt(a["mean_map_rmse_m"])])
    summary = _table(["track", "mission", "sweep", "runs", "errors", "completion", "cones hit", "off course",
                      "penalty [s]", "best lap [s]", "total [s]", "lap / limit", "pose RMSE [m]",
                      "map RMSE [m]"], agg_rows)
    run_rows, classes = [], []
    for r in rows:
        rid = html.escape(str(r["run_id"]))
        err = f'<span class="err">{html.escape(str(r.get("error") or ""))[:300]}</span>' if r.get("error") else ""
        run_rows.append([f'<a href="#{rid}">{rid}</a>', html.escape(str(r.get("status"))), _fmt(r.get("laps")),
                         _fmt(r.get("best_lap_s")), _fmt(r.get("total_time_s")), _fmt(r.get("limit_lap_time_s")),
                         _fmt(r.get("lap_time_ratio")), _fmt(r.get("cones_hit")), _fmt(r.get("off_course")),
                         _fmt(r.get("penalty_s"), 1), _fmt(r.get("pose_rmse_m")), _fmt(r.get("map_rmse_m")),
                         _fmt(r.get("eval_wall_s"), 1), _fmt(r.get("realtime_factor"), 1), err])
        classes.append("fail" if not r.get("ok", True) else ("" if r.get("completed") else "dnf"))
    runs_table = _table(["run", "status", "laps", "best lap [s]", "total [s]", "limit [s]", "lap / limit",
                         "cones", "off course", "penalty [s]", "pose RMSE [m]", "map RMSE [m]", "wall [s]",
                         "real-time x", "error"], run_rows, classes)
    meta_html = ""
    if meta:
        meta_html = "<ul>" + "".join(
            f"<li><b>{html.escape(str(k))}</b>: {html.escape(_fmt(v) if not isinstance(v, dict) else json.dumps(v))}</li>"
            for k, v in meta.items()) + "</ul>"
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>FSD evaluation</title><style>{_CSS}</style></head>
<body>
<h1>FSD evaluation: {len(rows)} runs</h1>
{meta_html}
<p>Files: <a href="results.csv">results.csv</a>, <a href="results.json">results.json</a>, traces in traces/.</p>
<h2>Summary</h2>
{summary}
<h2>Runs</h2>
{runs_table}
<h2>Lap times</h2>
<img src="plots/lap_times.png" alt="lap times">
<h2>Per-stage latency</h2>
<img src="plots/latency.png" alt="latency">
<h2>Each run</h2>
{''.join(sections)}
</body></html>
"""
    path = out / "report.html"
    path.write_text(page)
    return path


def clear_outputs(out_dir: str | Path) -> None:
    """Remove what an earlier evaluation wrote into ``out_dir`` (its traces, plots and result files)."""
    out = Path(out_dir)
    _clear(out / "traces", "*.csv")
    _clear(out / "plots", "*.png")
    for name in ("results.csv", "results.json", "report.html", "meta.json"):
        (out / name).unlink(missing_ok=True)
    for sub in ("traces", "plots"):
        d = out / sub
        if d.is_dir() and not any(d.iterdir()):
            shutil.rmtree(d, ignore_errors=True)
