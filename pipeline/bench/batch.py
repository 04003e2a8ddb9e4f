"""``microservo bench batch``: a plain serial loop vs the Ray engine with 1 and 2 workers, and Ray's cost per task.

The work is ``--tasks`` geometry-only servo runs of ``paper-experiment.toml``
cut to ``--duration`` seconds (the tasks of ``microservo sweep``:
:func:`pipeline.sweep.run_sample`, b's start drawn per sample), run three
ways in one process: a plain ``for`` loop, then :func:`pipeline.engine.run_tasks`
on a local cluster with at most 1 and 2 tasks in flight, in ``--repeat``
interleaved rounds (a change of the machine's load falls on all three; the
medians are compared).  Each way is warmed up first (imports and compiled kernels; Ray: one round of tasks so that
every worker process has started).  The cost Ray adds per task is measured
twice: the round trip of a trivial task (:func:`pipeline.sweep.run_seed`),
one at a time, and the 1-worker run's time minus the serial loop's, per
task.  The same-run yardstick (``cv2.Canny`` of both frames of a 2448x2048
pair) and the load average are printed with the rates.
"""

from __future__ import annotations

import os
import statistics
import time

from pipeline import SCENARIOS_DIR

HELP = "serial loop vs Ray with 1 and 2 workers on servo runs, and Ray's cost per task"

TARGET_SPEEDUP = 1.8
TARGET_OVERHEAD_MS = 50.0
_TRIVIAL_TASKS = 100
_VARY = "objects.b.end_center_um=box([-2000,-2000,-1500],[2000,2000,1500])"


def add_arguments(parser) -> None:
    parser.add_argument("--tasks", type=int, default=16, help="servo runs per way (default 16)")
    parser.add_argument("--duration", type=float, default=4.0, metavar="SEC", help="simulated seconds per run (default 4: 200 steps)")
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds of the three (default 3; the medians are compared)")


def run(args) -> int:
    import tomllib

    from pipeline.bench._timing import print_table, yardstick_ms
    from pipeline.engine import connect, run_tasks
    from pipeline.sweep import parse_vary, run_sample, run_seed

    if args.tasks < 2 or not args.duration > 0 or args.repeat < 1:
        raise ValueError(f"--tasks, --duration, --repeat: expected >= 2, > 0, >= 1, got {args.tasks}, {args.duration}, {args.repeat}")
    path = SCENARIOS_DIR / "paper-experiment.toml"
    table = tomllib.loads(path.read_text(encoding="utf-8"))
    table["scenario"]["duration_s"] = args.duration
    varies = [parse_vary(_VARY)]
    items = [(str(path), table, varies, 0, k, "detach") for k in range(args.tasks)]
    warmup = [(str(path), table, varies, 0, args.tasks + k, "detach") for k in range(2)]

    def serial() -> float:
        t0 = time.perf_counter()
        for item in items:
            run_sample(*item)
        return time.perf_counter() - t0

    def on_ray(workers: int) -> float:
        t0 = time.perf_counter()
        run_tasks(run_sample, items, lambda k, v: None, workers=workers, progress=False)
        return time.perf_counter() - t0

    run_sample(*warmup[0])
    t0 = time.perf_counter()
    timed: dict = {"serial": [], 1: [], 2: []}
    with connect(workers=2) as cluster:
        t_start = time.perf_counter() - t0
        run_tasks(run_sample, warmup, lambda k, v: None, workers=2, progress=False)
        for _ in range(args.repeat):  # interleaved, so that a change of the machine's load falls on all three
            timed["serial"].append(serial())
            timed[1].append(on_ray(1))
            timed[2].append(on_ray(2))
        t0 = time.perf_counter()
        run_tasks(run_seed, [(0, k) for k in range(_TRIVIAL_TASKS)], lambda k, v: None, workers=1, progress=False)
        round_trip_ms = (time.perf_counter() - t0) / _TRIVIAL_TASKS * 1e3
    yardstick = yardstick_ms()
    n = args.tasks
    steps = int(round(args.duration * 50))
    t = {k: statistics.median(v) for k, v in timed.items()}
    print(f"{n} geometry-only servo runs of {path.name}, {steps} steps each, median of {args.repeat} interleaved rounds; {cluster}; "
          f"cluster start {t_start:.1f} s (not counted); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(other work may share them)")
    speedup = t["serial"] / t[2]
    rows = [["plain serial loop", n, min(timed["serial"]), t["serial"], n / t["serial"], 1.0, "", ""],
            ["Ray, 1 worker", n, min(timed[1]), t[1], n / t[1], t["serial"] / t[1], "", ""],
            ["Ray, 2 workers", n, min(timed[2]), t[2], n / t[2], speedup, f">= {TARGET_SPEEDUP:g}",
             "met" if speedup >= TARGET_SPEEDUP else "NOT MET"]]
    header = ["engine", "tasks", "min s", "median s", "tasks/s", "ratio", "target", ""]
    print_table("throughput (tasks per second; ratio: vs the serial loop)", header, rows)
    print(f"  Ray, 2 workers vs 1 worker: {t[1] / t[2]:.2f}x")
    per_task_ms = (t[1] - t["serial"]) / n * 1e3
    worst = max(round_trip_ms, per_task_ms)
    print_table("Ray's cost per task (ms)", ["measure", "ms", "target", ""], [
        [f"round trip of a trivial task, one at a time ({_TRIVIAL_TASKS} tasks)", round_trip_ms, "", ""],
        ["Ray 1 worker minus the serial loop, per servo run", per_task_ms, "", ""],
        ["the larger", worst, f"<= {TARGET_OVERHEAD_MS:g}", "met" if worst <= TARGET_OVERHEAD_MS else "NOT MET"],
    ])
    print(f"yardstick: cv2.Canny(50, 150) of both frames of a 2448x2048 pair, median {yardstick:.2f} ms")
    return 0
