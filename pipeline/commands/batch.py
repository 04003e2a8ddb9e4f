"""``microservo batch SRC... --out DIR/``: ``process`` on many sources, one Ray task per source.

Every source ``process`` reads (a folder, a file; shell globs; a ``.txt`` file
listing sources) gets ``DIR/<name>/run.mcap``, ``poses.csv``, ``process.txt``
and ``result.json`` (:mod:`pipeline.batch`); ``DIR/summary.csv`` and
``DIR/index.html`` list every source: frames, statuses, measured diameters,
accuracy against the source's truth, wall time, or the error.  Options that
batch does not know are ``process``'s and go to every source's run
(``--track-accel 5``, ``--image-every 10``; give them after the sources).
A source already done with the same inputs and options is skipped.  Ray: a
local cluster on this machine's cores, bound to 127.0.0.1, or ``--address``
(``RAY_ADDRESS``) to join one (:mod:`pipeline.engine`).

Exit 0 when some source gave poses (failed ones are listed), 2 when none
did, 130 after Ctrl-C (finished sources are complete, the summary lists the
others as ``cancelled``).
"""

from __future__ import annotations

import sys
from pathlib import Path

HELP = "process many recordings on Ray (local cores or a cluster): one run log and poses.csv each, a summary"


def add_arguments(parser) -> None:
    parser.add_argument("sources", nargs="+", metavar="SRC",
                        help="recordings process reads (folders or files), shell globs, or a .txt file of them, one a line")
    parser.add_argument("--out", required=True, metavar="DIR/", help="output folder: one sub-folder per source, summary.csv, index.html")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="join this Ray cluster (default: RAY_ADDRESS, else a local cluster on 127.0.0.1)")
    parser.add_argument("--workers", type=int, metavar="N", help="at most N sources at once (default: the cluster's CPUs)")
    parser.add_argument("--retries", type=int, default=3, metavar="N",
                        help="re-run a source whose worker died (killed, out of memory) up to N times (default 3)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    # the options batch does not know are process's: cli.main hands them over here
    parser.set_defaults(forwarded=[])
    parser.epilog = ("Any other option is process's (see microservo process --help) and goes to every source's run; "
                     "give such options after the sources.")


def run(args) -> int:
    from pipeline import batch
    from pipeline.engine import TaskFailed, connect, run_tasks

    out_dir = Path(args.out)
    process_argv = list(args.forwarded)
    batch.process_arguments("SRC", out_dir, process_argv)  # a wrong process option stops here, before any task
    sources = batch.expand_sources(args.sources)
    names = batch.output_names(sources, out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digests = [batch.source_digest(s, process_argv) for s in sources]
    rows = [batch.completed_row(out_dir / name, digest) for name, digest in zip(names, digests)]
    todo = [k for k, row in enumerate(rows) if row is None]
    print(f"batch: {len(sources)} sources, {len(sources) - len(todo)} already done -> {out_dir}")

    def on_result(i: int, value) -> None:
        k = todo[i]
        rows[k] = batch.write_outputs(out_dir / names[k], sources[k], digests[k], value)
        if isinstance(value, TaskFailed):
            print(f"  {sources[k]}: failed: {value}", file=sys.stderr)

    interrupted = False
    try:
        if todo:
            with connect(args.address, workers=args.workers) as cluster:
                print(f"  {cluster}")
                run_tasks(batch.process_source, [(sources[k], process_argv) for k in todo], on_result,
                          workers=args.workers, retries=args.retries, progress=not args.quiet, desc="batch")
    except KeyboardInterrupt:
        interrupted = True
    final = [r if r is not None else {"source": s, "name": n, "status": "cancelled"} for r, s, n in zip(rows, sources, names)]
    batch.write_summary(out_dir, final)
    ok = sum(r["status"] == "ok" for r in final)
    failed = sum(r["status"] == "failed" for r in final)
    cancelled = len(final) - ok - failed
    print(f"batch: {ok} ok, {failed} failed, {cancelled} cancelled; wrote {out_dir / 'summary.csv'}, {out_dir / 'index.html'}")
    if interrupted:
        print("batch: interrupted; the finished sources are complete, a re-run does the rest", file=sys.stderr)
        return 130
    return 0 if ok else 2
