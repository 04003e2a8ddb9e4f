"""Monte Carlo of servo runs: scenario fields drawn per sample, every mode run from the same draws.

A sweep is a scenario file (parsed once: its TOML tables), a list of
:class:`Vary` (``--vary 'objects.b.end_center_um=box([-4000,-3000,2000],[4000,3000,6000])'``),
the controller modes and a seed.  Sample ``k`` draws its values with its own
generator, seeded by :func:`run_seed` ``(seed, k)``, sets each field in a copy
of the tables by its dotted path (:func:`set_field`; a scalar drawn for an
array field fills the array: ``servo.k_pp=choice(0.2,0.3)`` is ``k_pp = c I``),
sets ``scenario.seed`` to the same run seed (the noise of the geometry-only
poses, the stage's disturbance, the renders) and ``servo.mode``, and hands
the result to the scenario reader (:func:`pipeline.servo.load_servo_scenario`
with ``table``), which checks every field as it checks a file.  So any field
the reader knows can be varied, and sample ``k`` is the same whether it runs
in a sweep of 20 or alone (``--sample k``).

:func:`run_sample` is one task: the run's :class:`~pipeline.servo.ServoSummary`
(from the ground truth) as one row of ``runs.csv`` (:func:`run_columns`):
the sample, mode and seed, b's start, the drawn values, then every field of
the summary except the wall time (so that a sweep is reproducible byte for
byte), and ``error`` for a run that raised.  Distributions:

* ``box(lo, hi)``: uniform in the box (numbers, or arrays of the field's length);
* ``choice(v1, v2, ...)``: one of the values, each as likely;
* ``cone(half_angle_deg)``: a unit vector uniform (in solid angle) within the cone of
  that half-angle about the scenario's own value of the field (an axis).
"""

from __future__ import annotations

import ast
import copy
import csv
import dataclasses
import html
import io
import math
import re
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DISTRIBUTIONS",
    "Vary",
    "parse_vary",
    "get_field",
    "set_field",
    "run_seed",
    "sample_table",
    "run_sample",
    "run_columns",
    "write_runs_csv",
    "read_runs_csv",
    "write_report",
]

#: The distributions ``--vary`` knows.
DISTRIBUTIONS = ("box", "choice", "cone")
_VARY = re.compile(r"^\s*([A-Za-z_][\w]*(?:\.[A-Za-z_][\w]*)+)\s*=\s*([a-z]+)\s*\((.*)\)\s*$", re.S)
#: Outcomes of a run, in the plots' order, with their colours.
OUTCOMES = {"converged, no contact": "tab:green", "converged after contact": "tab:orange",
            "not converged": "tab:red", "error": "black"}


@dataclass(frozen=True)
class Vary:
    """One ``--vary PATH=DIST(ARGS)``: the field's dotted path in the scenario's tables and how it is drawn."""

    path: str
    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator, current):
        """A value for the field whose scenario value is ``current``."""
        if self.kind == "box":
            lo, hi = (np.asarray(a, float) for a in self.args)
            value = rng.uniform(lo, hi)
            return value.tolist() if value.ndim else float(value)
        if self.kind == "choice":
            return copy.deepcopy(self.args[int(rng.integers(len(self.args)))])
        c = np.asarray(current, float)
        c = c / np.linalg.norm(c)
        u = np.cross(c, [1.0, 0.0, 0.0] if abs(c[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(c, u)
        cos_t = rng.uniform(math.cos(math.radians(self.args[0])), 1.0)
        phi = rng.uniform(0.0, 2 * math.pi)
        sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
        return (cos_t * c + sin_t * (math.cos(phi) * u + math.sin(phi) * v)).tolist()

    def columns(self) -> list[str]:
        """This field's columns in ``runs.csv``: ``path``, or ``path[i]`` for each element of an array value."""
        first = [0.0] * 3 if self.kind == "cone" else self.args[0]  # choice: the first value's shape
        width = len(first) if isinstance(first, list) else 0
        return [f"{self.path}[{i}]" for i in range(width)] if width else [self.path]


def parse_vary(text: str) -> Vary:
    """Read ``PATH=box(lo, hi) | choice(v, ...) | cone(deg)``; ``ValueError`` saying what is wrong."""
    m = _VARY.match(text)
    where = f"--vary {text!r}"
    if m is None:
        raise ValueError(f"{where}: expected PATH=DIST(ARGS) with a dotted PATH (objects.b.end_center_um) "
                         f"and DIST one of {', '.join(DISTRIBUTIONS)}")
    path, kind, inner = m.groups()
    if kind not in DISTRIBUTIONS:
        raise ValueError(f"{where}: expected a distribution among {', '.join(DISTRIBUTIONS)}, got {kind!r}")
    try:
        args: tuple = ast.literal_eval(f"({inner},)") if inner.strip() else ()
    except (ValueError, SyntaxError):
        raise ValueError(f"{where}: the arguments {inner!r} are not numbers, strings or [arrays]") from None
    if kind == "box":
        ok = len(args) == 2 and all(_numbers(a) for a in args) and np.shape(args[0]) == np.shape(args[1])
        if not ok or np.any(np.asarray(args[0], float) > np.asarray(args[1], float)):
            raise ValueError(f"{where}: expected box(lo, hi), two numbers or two arrays of numbers of one length, lo <= hi")
    elif kind == "choice" and not args:
        raise ValueError(f"{where}: expected choice(v1, v2, ...) with at least one value")
    elif kind == "cone" and not (len(args) == 1 and _numbers(args[0]) and np.ndim(args[0]) == 0 and 0 < args[0] <= 180):
        raise ValueError(f"{where}: expected cone(half_angle_deg) with 0 < half_angle_deg <= 180, got {inner.strip()!r}")
    return Vary(path, kind, tuple(args))


def _numbers(value) -> bool:
    items = value if isinstance(value, list) else [value]
    return bool(items) and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in items)


def get_field(table: dict, path: str):
    """The value at a dotted path of the scenario's tables (None when absent; ``ValueError`` when a table on the way is)."""
    node: Any = table
    for key in path.split(".")[:-1]:
        node = node.get(key) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            raise ValueError(f"--vary {path}: the scenario has no table [{path.rsplit('.', 1)[0]}]")
    return node.get(path.rsplit(".", 1)[1])


def set_field(table: dict, path: str, value) -> None:
    """Set a dotted path in the tables in place; a scalar for an array field fills the array."""
    current = get_field(table, path)
    if isinstance(current, list) and not isinstance(value, list):
        value = [value] * len(current)
    node = table
    for key in path.split(".")[:-1]:
        node = node[key]
    node[path.rsplit(".", 1)[1]] = value


def run_seed(seed: int, sample: int) -> int:
    """Sample ``sample``'s seed: its draws and its run's noise (a 32-bit word of numpy's SeedSequence of both)."""
    return int(np.random.SeedSequence([seed, sample]).generate_state(1)[0])


def sample_table(table: dict, varies: Sequence[Vary], seed: int, sample: int) -> tuple[dict, dict]:
    """The tables of sample ``sample`` and its drawn values (path -> value); ``table`` is not changed."""
    s = run_seed(seed, sample)
    rng = np.random.default_rng(s)
    out = copy.deepcopy(table)
    drawn = {}
    for vary in varies:
        current = get_field(out, vary.path)
        if vary.kind == "cone" and not (isinstance(current, list) and len(current) == 3 and _numbers(current)):
            raise ValueError(f"--vary {vary.path}=cone(...): expected the scenario to give the field an axis of 3 numbers, got {current!r}")
        drawn[vary.path] = vary.draw(rng, current)
        set_field(out, vary.path, drawn[vary.path])
    out.setdefault("scenario", {})["seed"] = s
    return out, drawn


#: ServoSummary fields left out of ``runs.csv`` (the wall times differ from run to run).
_NOT_IN_RUNS = ("wall_s", "first_step_s")


def run_columns(varies: Sequence[Vary]) -> list[str]:
    """The columns of ``runs.csv`` for these ``--vary``."""
    from pipeline.servo import ServoSummary

    summary = [f.name for f in dataclasses.fields(ServoSummary) if f.name not in _NOT_IN_RUNS]
    drawn = [c for v in varies for c in v.columns()]
    return ["sample", "mode", "seed", "start_x_um", "start_y_um", "start_z_um", *drawn, "converged", *summary, "error"]


def _cell(value) -> str:
    """A value as ``runs.csv`` writes it: as the log's CSV export writes its cells (floats exactly, None empty, true/false)."""
    from pipeline.log._export import _cell as export_cell

    return str(export_cell(value))


def run_sample(source: str, table: dict, varies: Sequence[Vary], seed: int, sample: int, mode: str, rendered: bool = False,
               keep_log: bool = False) -> tuple[dict, bytes | None]:
    """One run of the sweep: ``(row, log)``; ``row`` maps :func:`run_columns` to strings, ``log`` the run log's bytes with ``keep_log``.

    A run that raises a scenario or input error fills ``error`` (other
    exceptions propagate: they are bugs, and the engine reports them).
    """
    from microservo.errors import MicroservoError
    from pipeline.servo import load_servo_scenario, run_servo

    row = {"sample": str(sample), "mode": mode, "seed": str(run_seed(seed, sample))}
    log = None
    try:
        tables, drawn = sample_table(table, varies, seed, sample)
        tables.setdefault("servo", {})["mode"] = mode
        for vary in varies:
            value = drawn[vary.path]
            row |= dict(zip(vary.columns(), map(_cell, value if isinstance(value, list) else [value])))
        scenario, render = load_servo_scenario(source, tables)
        row |= dict(zip(("start_x_um", "start_y_um", "start_z_um"), map(_cell, map(float, scenario.b.end_center_um))))
        with tempfile.TemporaryDirectory(prefix="microservo-sweep-") as tmp:
            path = Path(tmp) / "run.mcap"
            summary = run_servo(scenario, path, render=render if rendered else None, progress=False,
                                config_extra={"scenario": source, "loop": "rendered" if rendered else "geometry-only"})
            log = path.read_bytes() if keep_log else None
        fields = {f.name: getattr(summary, f.name) for f in dataclasses.fields(summary) if f.name not in _NOT_IN_RUNS}
        row |= {"converged": _cell(summary.converged_at_s is not None)} | {k: _cell(v) for k, v in fields.items()}
    except (MicroservoError, ValueError) as exc:
        row["error"] = str(exc)
    return row, log


def write_runs_csv(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> None:
    """``runs.csv``: one row per run, by sample then mode as given (a temporary name, then renamed)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({c: r.get(c, "") for c in columns} for r in rows)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text.getvalue(), encoding="utf-8")
    tmp.replace(path)


def read_runs_csv(path: Path) -> tuple[list[str], list[dict]]:
    """The columns and rows (strings) of a ``runs.csv``; empty when it cannot be read."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            return list(reader.fieldnames or []), rows
    except (OSError, csv.Error, UnicodeDecodeError):
        return [], []


def outcome(row: dict) -> str:
    """The run's outcome (:data:`OUTCOMES`)."""
    if row.get("error"):
        return "error"
    if row.get("converged") != "true":
        return "not converged"
    return "converged, no contact" if row.get("contact_events") == "0" else "converged after contact"


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate k/n (95 %)."""
    if n == 0:
        return 0.0, 0.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # at k = 0 and k = n the bounds are exactly 0 and 1 (the formula's rounding would leave them 1e-16 outside p)
    return (centre - half if k > 0 else 0.0), (centre + half if k < n else 1.0)


def write_report(out_dir: Path, rows: Sequence[dict], modes: Sequence[str], title: str, a_center_um, a_diameter_um: float) -> list[str]:
    """The plots (PNG) and ``index.html`` of a sweep's runs; returns the lines of its success table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_mode = {m: [r for r in rows if r["mode"] == m] for m in modes}
    table = []
    for m in modes:
        runs = by_mode[m]
        n = len(runs)
        converged = sum(r.get("converged") == "true" for r in runs)
        clean = sum(outcome(r) == "converged, no contact" for r in runs)
        lo, hi = _wilson(converged, n)
        errors = sum(outcome(r) == "error" for r in runs)
        table.append((m, n, converged, clean, lo, hi, errors))

    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = np.arange(len(modes))
    rate = [c / n if n else 0 for _, n, c, *_ in table]
    ax.bar(x - 0.2, rate, 0.4, label="converged", color="tab:blue",
           yerr=[[r - t[4] for r, t in zip(rate, table)], [t[5] - r for r, t in zip(rate, table)]], capsize=4)
    ax.bar(x + 0.2, [t[3] / t[1] if t[1] else 0 for t in table], 0.4, label="converged without contact", color="tab:green")
    ax.set_xticks(x, [f"{m}\n(n={t[1]})" for m, t in zip(modes, table)])
    ax.set_ylim(0, 1.3)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("fraction of runs")
    ax.set_title("success rate per mode (95 % Wilson interval)")
    ax.legend(loc="upper center", ncol=2, fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "success.png", dpi=110)
    plt.close(fig)

    for name, column, heading, keep in (
        ("convergence.png", "converged_at_s", "time to converge (s), runs that converged", lambda r: r.get("converged") == "true"),
        ("penetration.png", "max_penetration_um", "maximum penetration (µm), runs that touched a",
         lambda r: r.get("contact_events") not in ("0", "", None)),
    ):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        values = {m: [float(r[column]) for r in by_mode[m] if keep(r) and r.get(column)] for m in modes}
        every = [v for vs in values.values() for v in vs]
        if every:
            bins = np.linspace(min(every), max(every) if max(every) > min(every) else min(every) + 1, 30).tolist()
            for m in modes:
                ax.hist(values[m], bins=bins, histtype="step", linewidth=1.5, label=f"{m} ({len(values[m])} runs)")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no such run", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(heading)
        ax.set_ylabel("runs")
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)

    fig, axes = plt.subplots(1, len(modes), figsize=(4.2 * len(modes), 4.2), squeeze=False, sharex=True, sharey=True)
    for ax, m in zip(axes[0], modes):
        ax.add_patch(plt.Circle((a_center_um[0], a_center_um[1]), a_diameter_um / 2, fill=False, color="grey", linestyle="--"))
        for name, colour in OUTCOMES.items():
            pts = [(float(r["start_x_um"]), float(r["start_y_um"])) for r in by_mode[m] if outcome(r) == name and r.get("start_x_um")]
            if pts:
                ax.scatter(*zip(*pts), s=9, color=colour, label=f"{name} ({len(pts)})")
        ax.set_title(m)
        ax.set_xlabel("b's start x (µm)")
        ax.set_aspect("equal", adjustable="box")
        if ax.collections:
            ax.legend(fontsize=7, loc="upper right")
    axes[0][0].set_ylabel("b's start y (µm)")
    fig.suptitle("starting positions of b (top view; a's end disk dashed), by outcome")
    fig.tight_layout()
    fig.savefig(out_dir / "starts.png", dpi=110)
    plt.close(fig)

    lines = [f"  {'mode':8} {'runs':>6} {'converged':>10} {'rate':>7} {'95% interval':>15} {'no contact':>11} {'errors':>7}"]
    rows_html = []
    for m, n, c, clean, lo, hi, errors in table:
        rate_s = f"{c / n:.3f}" if n else "-"
        lines.append(f"  {m:8} {n:6d} {c:10d} {rate_s:>7} {f'[{lo:.3f}, {hi:.3f}]':>15} {clean:11d} {errors:7d}")
        rows_html.append(f"<tr><td>{html.escape(m)}</td><td>{n}</td><td>{c}</td><td>{rate_s}</td>"
                         f"<td>[{lo:.3f}, {hi:.3f}]</td><td>{clean}</td><td>{errors}</td></tr>")
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>microservo sweep</title>
<style>body{{font-family:sans-serif}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:2px 8px}}</style>
</head><body><h1>microservo sweep: {html.escape(title)}</h1>
<p>{len(rows)} runs (<a href="runs.csv">runs.csv</a>). Converged: within 1 µm and 0.01° of the goal from some time to the
end of the run, judged from the ground truth.</p>
<table><tr><th>mode</th><th>runs</th><th>converged</th><th>rate</th><th>95 % interval</th><th>converged without contact</th>
<th>errors</th></tr>{"".join(rows_html)}</table>
<p><img src="success.png"> <img src="convergence.png"> <img src="penetration.png"></p>
<p><img src="starts.png"></p>
</body></html>
"""
    (out_dir / "index.html").write_text(page, encoding="utf-8")
    return lines
