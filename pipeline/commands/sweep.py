"""``microservo sweep SCENARIO --samples N --out DIR/``: a Monte Carlo of servo runs on Ray, one task per run.

Each sample draws the ``--vary`` fields (:mod:`pipeline.sweep`) and runs
every ``--modes`` mode from the same draws, geometry-only unless
``--rendered``.  ``DIR/runs.csv`` has one row per run; ``DIR/index.html``
the success rate per mode, the distributions of the convergence time and
the penetration depth and b's starting positions by outcome (PNG plots
next to it).  ``DIR/sweep.json`` records the sweep's configuration and its
content hash: a re-run of the same sweep keeps the runs already in
``runs.csv`` and runs the others (more ``--samples`` extend it); a folder
holding another sweep's runs is refused.  ``--sample K`` runs sample K alone, and also writes its run logs
(``DIR/logs/K-MODE.mcap``).
"""

from __future__ import annotations

import sys
from pathlib import Path

#: runs.csv is rewritten with the finished runs at most this often during a sweep (s).
_SAVE_EVERY_S = 30.0

HELP = "Monte Carlo of servo runs on Ray: scenario fields drawn per sample, modes compared; runs.csv and plots"


def add_arguments(parser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO", help="servo scenario (TOML), e.g. data/scenarios/paper-experiment.toml")
    parser.add_argument("--samples", type=int, default=100, metavar="N", help="samples 0..N-1 (default 100); each runs every mode")
    parser.add_argument("--out", required=True, metavar="DIR/", help="output folder: runs.csv, index.html, plots")
    parser.add_argument("--vary", action="append", default=[], metavar="PATH=DIST",
                        help="a field drawn per sample: box(lo, hi), choice(v, ...), cone(half_angle_deg) "
                             "(repeatable; e.g. 'objects.b.end_center_um=box([-4000,-3000,2000],[4000,3000,6000])')")
    parser.add_argument("--modes", metavar="M,M", help="controller modes, comma-separated (detach, avoid, naive; default: the scenario's)")
    parser.add_argument("--seed", type=int, metavar="S", help="the sweep's seed (default: the scenario's scenario.seed)")
    parser.add_argument("--rendered", action="store_true", help="the full loop through rendered frames (default: geometry-only)")
    parser.add_argument("--sample", type=int, action="append", metavar="K", help="run only sample K (repeatable), writing its run logs too")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="join this Ray cluster (default: RAY_ADDRESS, else a local cluster on 127.0.0.1)")
    parser.add_argument("--workers", type=int, metavar="N", help="at most N runs at once (default: the cluster's CPUs)")
    parser.add_argument("--retries", type=int, default=3, metavar="N", help="re-run a run whose worker died up to N times (default 3)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    import hashlib
    import json
    import time
    import tomllib

    from microservo import __version__
    from microservo.errors import InputError, ScenarioError
    from pipeline.control import MODES
    from pipeline.engine import TaskFailed, connect, run_tasks
    from pipeline.servo import load_servo_scenario
    from pipeline.sweep import parse_vary, read_runs_csv, run_columns, run_sample, sample_table, write_report, write_runs_csv

    if args.samples < 1:
        raise ValueError(f"--samples: expected a count >= 1, got {args.samples}")
    path = Path(args.scenario)
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    scenario, _ = load_servo_scenario(path, table)
    varies = [parse_vary(v) for v in args.vary]
    modes = args.modes.split(",") if args.modes else [scenario.control.mode]
    for m in modes:
        if m not in MODES:
            raise ValueError(f"--modes: expected modes among {', '.join(MODES)}, got {m!r}")
    seed = scenario.seed if args.seed is None else args.seed
    samples = sorted(set(args.sample)) if args.sample else list(range(args.samples))
    if any(k < 0 for k in samples):
        raise ValueError(f"--sample: expected sample numbers >= 0, got {min(samples)}")
    sample_table(table, varies, seed, samples[0])  # a --vary whose tables are not there stops here (values: in each row)

    out_dir = Path(args.out)
    config = {"scenario": str(path), "tables": table, "vary": list(args.vary), "modes": modes, "seed": seed,
              "rendered": args.rendered, "version": __version__}
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
    columns = run_columns(varies)
    try:
        previous = json.loads((out_dir / "sweep.json").read_text()).get("digest")
    except (OSError, ValueError, AttributeError):
        previous = None
    old_columns, old_rows = read_runs_csv(out_dir / "runs.csv")
    if old_rows and (previous != digest or old_columns != columns):
        raise InputError(f"{out_dir}: holds the runs of another sweep (another scenario, --vary, --modes, --seed or --rendered); "
                         "give another --out, or delete it")
    done: dict = {(r["sample"], r["mode"]): r for r in old_rows}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sweep.json").write_text(json.dumps(config | {"digest": digest}, indent=1), encoding="utf-8")

    keep_log = bool(args.sample)
    todo = [(k, m) for k in samples for m in modes if keep_log or (str(k), m) not in done]
    loop = "rendered" if args.rendered else "geometry-only"
    print(f"sweep: {path.name}, {len(samples)} samples x {len(modes)} modes ({', '.join(modes)}), {loop}, seed {seed}; "
          f"{len(samples) * len(modes) - len(todo)} runs already done -> {out_dir}")
    failures: list[str] = []
    order = {m: i for i, m in enumerate(modes)}

    def finished_rows() -> list[dict]:
        return sorted((r for key, r in done.items() if key[1] in order), key=lambda r: (int(r["sample"]), order[r["mode"]]))

    saved = [time.monotonic()]

    def on_result(i: int, value) -> None:
        k, m = todo[i]
        if isinstance(value, TaskFailed):
            row, log = {"sample": str(k), "mode": m, "error": str(value)}, None
        else:
            row, log = value
        if row.get("error"):
            failures.append(f"sample {k}, {m}: {row['error']}")
        if log is not None:
            (out_dir / "logs").mkdir(exist_ok=True)
            (out_dir / "logs" / f"{k}-{m}.mcap").write_bytes(log)
        done[(str(k), m)] = row
        if time.monotonic() - saved[0] > _SAVE_EVERY_S:  # a driver killed outright loses at most this much
            write_runs_csv(out_dir / "runs.csv", columns, finished_rows())
            saved[0] = time.monotonic()

    interrupted = False
    t0 = time.perf_counter()
    try:
        if todo:
            with connect(args.address, workers=args.workers) as cluster:
                print(f"  {cluster}")
                items = [(str(path), table, varies, seed, k, m, args.rendered, keep_log) for k, m in todo]
                run_tasks(run_sample, items, on_result, workers=args.workers, retries=args.retries, progress=not args.quiet, desc="sweep")
    except KeyboardInterrupt:
        interrupted = True
    wall_s = time.perf_counter() - t0
    rows = finished_rows()
    write_runs_csv(out_dir / "runs.csv", columns, rows)
    lines = write_report(out_dir, rows, modes, f"{path.name}, {len(rows)} runs, {loop}", scenario.a.end_center_um, scenario.a.diameter_um)
    print(f"sweep: {len(rows)} runs in runs.csv ({len(todo)} run now in {wall_s:.1f} s); wrote {out_dir / 'index.html'}")
    print("\n".join(lines))
    for line in failures[:20]:
        print(f"  error: {line}", file=sys.stderr)
    if interrupted:
        print("sweep: interrupted; runs.csv holds the finished runs, a re-run does the rest", file=sys.stderr)
        return 130
    return 0 if any(not r.get("error") for r in rows) else 2
