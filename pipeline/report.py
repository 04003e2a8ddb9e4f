"""The report of a servo run: PNG plots and an HTML page, from the run log.

Every figure is drawn from what the log holds; the measures that judge the
run (errors, contacts, penetration) come from ``/truth`` through the same
:class:`pipeline.servo.TruthMonitor` as the run's own summary:

* ``trajectory.png`` -- b's end centre seen from the top (world x, y) with a's
  outline, b's start and goal and the straight path between them (the paper's
  Fig. 10), contact steps marked;
* ``error.png`` -- position and angle error of b against time (Fig. 12 e);
* ``contact_points.png`` -- where the detector put the contact points, relative
  to a's end centre, seen from the top and against depth (Fig. 12 f);
* ``commands.png`` -- the attraction and detach commands (Fig. 12 g);
* ``clearance.png`` -- the detector's clearance (on the estimates) and the true
  one against time, contact events marked;
* ``contacts.png`` -- the contact timeline: each true contact event's start,
  length and deepest penetration against time, with the detach command's
  size beside it (:func:`contact_events`);
* ``index.html`` -- the summary numbers, the table of contact events and the figures.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["ContactEvent", "RunSeries", "contact_events", "draw_trajectory", "read_series", "write_report"]


@dataclass(frozen=True)
class RunSeries:
    """The time series a report draws, one row per step (NaN where a step lacks the message)."""

    t_s: np.ndarray
    b_true_um: np.ndarray
    b_axis_true: np.ndarray
    a_center_um: np.ndarray
    a_axis: np.ndarray
    a_diameter_um: float
    b_diameter_um: float
    clearance_est_um: np.ndarray
    clearance_true_um: np.ndarray
    contact_true: np.ndarray
    contact_point_um: np.ndarray
    u_a: np.ndarray
    u_d: np.ndarray
    detach_active: np.ndarray
    desired_um: np.ndarray
    desired_axis: np.ndarray
    summary: object


@dataclass(frozen=True)
class ContactEvent:
    """One run of consecutive steps in true contact.

    Attributes
    ----------
    start_s : float
        Time of its first step (s).
    steps : int
        Its length in steps.
    depth_um : float
        The deepest true penetration during it (µm).
    detach_um_s : float
        The largest detach command ``|u_d|`` from its first step until the step after its last (µm/s;
        the command of a step moves b until the next one, so the push that ends a contact is the last one).
    detach_steps : int
        Steps of that stretch with the detach command on.
    """

    start_s: float
    steps: int
    depth_um: float
    detach_um_s: float
    detach_steps: int


def contact_events(series: RunSeries) -> list[ContactEvent]:
    """The run's true contact events, in time order (as many as its summary's ``contact_events``)."""
    hit = series.contact_true
    events = []
    k = 0
    ud = np.linalg.norm(np.nan_to_num(series.u_d), axis=1)
    while k < len(hit):
        if not hit[k]:
            k += 1
            continue
        end = k
        while end < len(hit) and hit[end]:
            end += 1
        push = slice(k, min(end + 1, len(hit)))
        events.append(ContactEvent(float(series.t_s[k]), end - k, float(-series.clearance_true_um[k:end].min()),
                                   float(ud[push].max()), int(series.detach_active[push].sum())))
        k = end
    return events


def read_series(path) -> RunSeries:
    """Read a servo run log into :class:`RunSeries` (``/truth`` must be present)."""
    from microservo.errors import MissingTopicError
    from pipeline.log import open_run
    from pipeline.servo import TruthMonitor

    run = open_run(path)
    if "/truth" not in run.topics:
        raise MissingTopicError(run.path, "has no /truth topic: a report needs a synthetic (servo) run's ground truth")
    control = run.config.get("control", {})
    desired = np.asarray(control.get("desired_end_center_um", [math.nan] * 3), float)
    desired_axis = np.asarray(control.get("desired_axis", [0.0, 0.0, 1.0]), float)
    dt_s = run.config.get("track", {}).get("dt_s", 0.02)
    monitor = TruthMonitor(desired, desired_axis, dt_s)
    rows = []
    topics = ["/truth", "/collision", "/control", "/stage"]
    for step in run.steps(topics=[t for t in topics if t in run.topics]):
        true = monitor(step)  # the detector's report on the true poses
        if true is None:
            continue
        truth, col, ctl = step.messages["/truth"], step.messages.get("/collision"), step.messages.get("/control")
        a, b = truth.objects["a"], truth.objects["b"]
        nan3 = [math.nan] * 3
        rows.append(
            (
                step.t_ns * 1e-9, b.end_center_um, b.axis, a.end_center_um, a.axis, a.diameter_um, b.diameter_um,
                col.clearance_um if col is not None and col.status == "ok" else math.nan,
                true.clearance_um, true.contact,
                (col.contact_point_um if col is not None and col.contact_point_um is not None else nan3),
                ctl.u_a if ctl is not None else nan3, ctl.u_d if ctl is not None else nan3,
                bool(ctl.detach_active) if ctl is not None else False,
            )
        )
    if not rows:
        raise MissingTopicError(run.path, "has no step with /truth")
    cols = list(zip(*rows))
    arr = [np.array(c, dtype=float) for c in cols]
    return RunSeries(
        t_s=arr[0], b_true_um=arr[1], b_axis_true=arr[2], a_center_um=arr[3][0], a_axis=arr[4][0],
        a_diameter_um=float(arr[5][0]), b_diameter_um=float(arr[6][0]),
        clearance_est_um=arr[7], clearance_true_um=arr[8], contact_true=arr[9].astype(bool),
        contact_point_um=arr[10], u_a=arr[11], u_d=arr[12], detach_active=arr[13].astype(bool),
        desired_um=desired, desired_axis=desired_axis / np.linalg.norm(desired_axis), summary=monitor.summary,
    )


def draw_trajectory(ax, s: RunSeries, title: str = "b's end centre seen from the top") -> None:
    """The paper's Fig. 10 on a matplotlib axis: b's end centre from the top, a's outline, b at start and goal, the straight path."""
    ang = np.linspace(0, 2 * np.pi, 200)
    ra, rb = s.a_diameter_um / 2, s.b_diameter_um / 2
    ax.fill(s.a_center_um[0] + ra * np.cos(ang), s.a_center_um[1] + ra * np.sin(ang), color="tab:red", alpha=0.3, label="a")
    for c, style, label in ((s.b_true_um[0], "k-", "b at the start"), (s.desired_um, "b-", "b at the goal")):
        ax.plot(c[0] + rb * np.cos(ang), c[1] + rb * np.sin(ang), style, lw=1, label=label)
    ax.plot([s.b_true_um[0, 0], s.desired_um[0]], [s.b_true_um[0, 1], s.desired_um[1]], "g:", lw=2, label="straight path")
    ax.plot(s.b_true_um[:, 0], s.b_true_um[:, 1], "m--", lw=1.5, label="b's end centre")
    hit = s.contact_true
    if hit.any():
        ax.plot(s.b_true_um[hit, 0], s.b_true_um[hit, 1], "rx", ms=6, label="in contact (truth)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title)


def write_report(log_path, out_dir) -> Path:
    """Write the figures and ``index.html`` of the run log ``log_path`` into ``out_dir``; return the page."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = read_series(log_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = []

    def save(fig, name, caption):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figures.append((name, caption))

    # trajectory from the top, Fig. 10
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    draw_trajectory(ax, s)
    save(fig, "trajectory.png", "b's end centre seen from the top, a's outline and the straight path (the paper's Fig. 10)")
    hit = s.contact_true
    ra = s.a_diameter_um / 2

    # state error, Fig. 12 e
    err = np.linalg.norm(s.b_true_um - s.desired_um, axis=1)
    ang_err = np.degrees(np.arccos(np.clip(s.b_axis_true @ s.desired_axis, -1, 1)))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(s.t_s, np.maximum(err, 1e-3), label="position error (µm)")
    ax.semilogy(s.t_s, np.maximum(ang_err * 100, 1e-3), label="angle error (0.01°)")
    ax.axhline(1.0, color="gray", ls=":", lw=1)
    ax.set_xlabel("t (s)")
    ax.legend()
    ax.set_title("state error of b (truth); the dotted line is 1 µm / 0.01°")
    save(fig, "error.png", "position and angle error of b against time (Fig. 12 e)")

    # contact points, Fig. 12 f
    cp = s.contact_point_um
    have = np.isfinite(cp[:, 0])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    ax1.add_patch(plt.Circle((0, 0), ra, color="tab:red", alpha=0.2))
    if have.any():
        ax1.plot(cp[have, 0], cp[have, 1], "k.", ms=5)
        ax2.plot(s.t_s[have], cp[have] @ s.a_axis, "k.", ms=5)
    ax1.set_aspect("equal")
    ax1.set_xlabel("x (µm)")
    ax1.set_ylabel("y (µm)")
    ax1.set_title("contact points relative to a's end centre, from the top")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("depth along a's axis (µm)")
    ax2.set_title(f"{int(have.sum())} steps with a contact point (detector)")
    save(fig, "contact_points.png", "contact point locations reported by the detector (Fig. 12 f)")

    # commands, Fig. 12 g
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for k, axn in enumerate("xyz"):
        axes[k].plot(s.t_s, s.u_a[:, k], label="u_a")
        axes[k].plot(s.t_s, s.u_d[:, k], label="u_d")
        axes[k].set_ylabel(f"{axn} (µm/s)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("attraction u_a and detach u_d commands")
    save(fig, "commands.png", "attraction and detach commands, world axes (Fig. 12 g)")

    # clearance
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(s.t_s, s.clearance_est_um, label="detector (estimates, a enlarged)")
    ax.plot(s.t_s, s.clearance_true_um, label="truth")
    if hit.any():
        ax.plot(s.t_s[hit], s.clearance_true_um[hit], "rx", label="contact (truth)")
    ax.axhline(0, color="gray", lw=1)
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("clearance (µm)")
    ax.legend(fontsize=8)
    ax.set_title("clearance between a and b")
    save(fig, "clearance.png", "clearance against time, contact events marked")

    # contact timeline: each event's start, length and depth, the detach command beside it
    events = contact_events(s)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    dt = float(np.median(np.diff(s.t_s))) if len(s.t_s) > 1 else 0.02
    for ev in events:
        ax1.add_patch(plt.Rectangle((ev.start_s, 0.0), ev.steps * dt, ev.depth_um, color="tab:red", alpha=0.6))
        ax1.annotate(f"{ev.start_s:.2f} s", (ev.start_s, ev.depth_um), fontsize=7, rotation=60, xytext=(0, 3), textcoords="offset points")
    penetration = np.where(s.contact_true, -s.clearance_true_um, 0.0)
    ax1.plot(s.t_s, penetration, "k-", lw=0.6, label="true penetration depth")
    ax1.set_ylim(0.0, max([ev.depth_um for ev in events], default=1.0) * 1.35)
    ax1.set_ylabel("depth (µm)")
    ax1.set_title(f"{len(events)} contact events: start, length (bar width) and deepest penetration (bar height)")
    ax1.legend(fontsize=8, loc="upper right")
    ax2.plot(s.t_s, np.linalg.norm(np.nan_to_num(s.u_d), axis=1), "tab:purple", lw=0.8, label="|u_d| (detach command)")
    ax2.plot(s.t_s, np.linalg.norm(np.nan_to_num(s.u_a), axis=1), "tab:green", lw=0.8, label="|u_a| (attraction)")
    ax2.set_yscale("symlog", linthresh=100)
    ax2.set_ylabel("command (µm/s)")
    ax2.set_xlabel("t (s)")
    ax2.legend(fontsize=8, loc="upper right")
    if events:
        last = events[-1].start_s + events[-1].steps * dt
        ax1.set_xlim(0.0, min(float(s.t_s[-1]), max(2.0, 1.25 * last)))
    save(fig, "contacts.png", "contact timeline: each contact event's start, length and depth against time, the detach command beside it")
    rows = "".join(
        f"<tr><td>{i + 1}</td><td>{ev.start_s:.2f}</td><td>{ev.steps}</td><td>{ev.steps * dt * 1e3:.0f}</td><td>{ev.depth_um:.2f}</td>"
        f"<td>{ev.detach_um_s:.0f}</td><td>{ev.detach_steps}</td></tr>"
        for i, ev in enumerate(events)
    )
    table = (
        "<h2>Contact events (ground truth)</h2><table border='1' cellpadding='3' style='border-collapse:collapse'>"
        "<tr><th>#</th><th>start (s)</th><th>steps</th><th>length (ms)</th><th>deepest (µm)</th>"
        f"<th>largest |u_d| (µm/s)</th><th>steps with detach on</th></tr>{rows}</table>"
    )

    lines = "".join(f"<li>{html.escape(line)}</li>" for line in s.summary.lines()[:-1])  # without the wall time
    imgs = "".join(f'<figure><img src="{n}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}</figcaption></figure>' for n, c in figures)
    page = out / "index.html"
    page.write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>microservo run report</title>"
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}img{max-width:100%}figure{margin:1.5em 0}</style>"
        f"</head><body><h1>Run report: {html.escape(str(log_path))}</h1><h2>Summary (ground truth)</h2><ul>{lines}</ul>"
        f"{table}{imgs}</body></html>",
        encoding="utf-8",
    )
    return page
