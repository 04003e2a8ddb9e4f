"""``microservo bench collision``: the detector against python-fcl and the paper's optimisation."""

from __future__ import annotations

import numpy as np

HELP = "collision detection: scalar detect vs python-fcl and SLSQP, detect_batch vs a python-fcl loop"

#: Length (µm) of the finite python-fcl cylinders standing in for semi-infinite ones.
FCL_LENGTH_UM = 1e6


def add_arguments(parser) -> None:
    parser.add_argument("--pairs", type=int, default=200_000, help="pairs for detect_batch (default 200000)")
    parser.add_argument("--scalar", type=int, default=3000, help="pairs timed one by one (default 3000)")
    parser.add_argument("--optimization", type=int, default=100, help="pairs for the SLSQP baseline (default 100)")
    parser.add_argument("--seed", type=int, default=2024, help="seed of the configurations (default 2024)")


def random_pairs(n: int, seed: int) -> dict[str, np.ndarray]:
    """The benchmark's (and the tests') configurations.

    a at the origin; b's end centre uniform in a 16 mm cube around it; both
    axes uniform on the sphere; diameters uniform in 0.4-6 mm.  About one
    pair in five is in contact.
    """
    rng = np.random.default_rng(seed)
    da = rng.normal(size=(n, 3))
    db = rng.normal(size=(n, 3))
    return {
        "a_end_centers": np.zeros((n, 3)),
        "a_axes": da / np.linalg.norm(da, axis=1)[:, None],
        "a_diameters": rng.uniform(400.0, 6000.0, n),
        "b_end_centers": rng.uniform(-8000.0, 8000.0, (n, 3)),
        "b_axes": db / np.linalg.norm(db, axis=1)[:, None],
        "b_diameters": rng.uniform(400.0, 6000.0, n),
    }


def pair(cfg: dict[str, np.ndarray], k: int):
    """Pair ``k`` of a :func:`random_pairs` configuration, as two :class:`~pipeline.collision.Cylinder`."""
    from pipeline.collision import Cylinder

    return (
        Cylinder(cfg["a_end_centers"][k], cfg["a_axes"][k], cfg["a_diameters"][k]),
        Cylinder(cfg["b_end_centers"][k], cfg["b_axes"][k], cfg["b_diameters"][k]),
    )


def fcl_pose(center_um: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation placing a python-fcl cylinder (z-centred) as our semi-infinite one."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    c = float(z @ axis)
    if np.linalg.norm(v) < 1e-12:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
        rot = np.eye(3) + vx + vx @ vx / (1.0 + c)
    return rot, center_um + rot[:, 2] * (FCL_LENGTH_UM / 2.0)


def run(args) -> int:
    import fcl

    from pipeline.bench._timing import median_seconds, print_table, yardstick_ms
    from pipeline.collision import detect, detect_batch
    from pipeline.collision.optimization import detect_optimization

    for name in ("pairs", "scalar", "optimization"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: expected a count >= 1, got {getattr(args, name)}")
    cfg = random_pairs(max(args.pairs, args.scalar, args.optimization), args.seed)
    n_all = len(cfg["a_diameters"])
    cyl = [pair(cfg, k) for k in range(args.scalar)]
    detect(*cyl[0])  # compile outside the timing
    detect_batch(**{k: v[:10] for k, v in cfg.items()})

    # python-fcl's poses and cylinders, once for the pairs of both peers: the scalar queries
    # (1.) and the loop over prebuilt pairs (2.)
    n_fcl = min(args.pairs, 50_000)
    poses = [
        (fcl_pose(cfg["a_end_centers"][k], cfg["a_axes"][k]), fcl_pose(cfg["b_end_centers"][k], cfg["b_axes"][k]))
        for k in range(max(args.scalar, n_fcl))
    ]
    geoms = [
        (fcl.Cylinder(cfg["a_diameters"][k] / 2, FCL_LENGTH_UM), fcl.Cylinder(cfg["b_diameters"][k] / 2, FCL_LENGTH_UM))
        for k in range(len(poses))
    ]

    # 1. scalar: per-pair time, median over pairs
    objs = [(fcl.CollisionObject(ga), fcl.CollisionObject(gb)) for ga, gb in geoms[: args.scalar]]
    request = fcl.CollisionRequest()

    def fcl_query(k):
        (ra, ta), (rb, tb) = poses[k]
        oa, ob = objs[k]
        oa.setTransform(fcl.Transform(ra, ta))
        ob.setTransform(fcl.Transform(rb, tb))
        return fcl.collide(oa, ob, request, fcl.CollisionResult())

    # pair by pair, one peer after the other: a change of the machine's load hits both alike
    times = np.array([
        [median_seconds(fn, repeat=3, number=3, warmup=0) for fn in (lambda k=k: detect(*cyl[k]), lambda k=k: fcl_query(k))]
        for k in range(args.scalar)
    ])
    ours, peer = times[:, 0], times[:, 1]
    contact = np.array([detect(*c).contact for c in cyl])
    opt = np.array(
        [median_seconds(lambda k=k: detect_optimization(*cyl[k]), repeat=1, number=1, warmup=0) for k in range(args.optimization)]
    )
    us = 1e6
    rows = []
    for label, mine, theirs, target in (
        ("detect (all pairs)", ours, peer, "<= 0.5"),
        ("detect, pairs apart", ours[~contact], peer[~contact], ""),
        ("detect, pairs in contact", ours[contact], peer[contact], ""),
        ("detect vs SLSQP (39)-(40)", ours[: args.optimization], opt, ""),
    ):
        m, t = np.median(mine), np.median(theirs)
        rows.append([label, m * us, t * us, m / t, target])
    print(f"configurations: {n_all} seeded pairs (seed {args.seed}), {contact.mean():.0%} of the scalar ones in contact")
    print_table(
        f"1. scalar query, median µs per pair over {args.scalar} pairs (python-fcl: transform set per query + collide)",
        ["query", "microservo", "peer", "ratio", "target"],
        rows,
    )

    # 2. batch: pairs per second
    batch_cfg = {k: v[: args.pairs] for k, v in cfg.items()}
    loop_objs = [
        (fcl.CollisionObject(ga, fcl.Transform(*pa)), fcl.CollisionObject(gb, fcl.Transform(*pb)))
        for (ga, gb), (pa, pb) in zip(geoms[:n_fcl], poses[:n_fcl])
    ]

    def fcl_loop():
        for oa, ob in loop_objs:
            fcl.collide(oa, ob, request, fcl.CollisionResult())

    # round by round, one after the other: a change of the machine's load hits all three alike
    runs = (lambda: detect_batch(**batch_cfg), fcl_loop, lambda: detect_batch(**batch_cfg, need="contact"))
    for fn in runs[::2]:
        fn()  # warm up: the first pass over the inputs and outputs
    t_batch, t_fcl, t_contact = np.median([[median_seconds(fn, repeat=1, number=1, warmup=0) for fn in runs] for _ in range(3)], axis=0)
    fcl_rate = n_fcl / t_fcl
    print_table(
        f"2. detect_batch, pairs per second ({args.pairs} pairs; python-fcl loop over {n_fcl} prebuilt pairs, collide only)",
        ["query", "microservo", "python-fcl", "ratio", "target"],
        [
            ["pairs/s, full report", args.pairs / t_batch, fcl_rate, args.pairs / t_batch / fcl_rate, ">= 3.0"],
            ['pairs/s, need="contact"', args.pairs / t_contact, fcl_rate, args.pairs / t_contact / fcl_rate, ">= 3.0"],
        ],
    )
    yardstick = yardstick_ms()
    print(f"yardstick: cv2.Canny(50, 150) of both frames of a 2448x2048 pair, median {yardstick:.2f} ms (issue 14's rates are for 5 ms)")
    print("3. the paper's own figures (Intel i3 3.3 GHz): projection 0.17-0.42 ms, optimisation about 33 ms, SWIFT about 5 ms")
    print(f"   here: projection (detect) {np.median(ours) * 1e3:.4f} ms, optimisation (SLSQP) {np.median(opt) * 1e3:.2f} ms")
    return 0
