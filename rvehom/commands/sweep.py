"""`rvehom sweep SCENE.toml -o out/sweep`: many strength runs over MPI sub-communicators, resumable.

    rvehom sweep workflows/scenes/small.toml -o out/sweep
    mpirun -n 2 rvehom sweep workflows/scenes/small.toml -o out/sweep --ranks-per-case 1

Re-running the same command resumes: cases with a valid result (same case hash) are skipped.
"""

from __future__ import annotations


def add_arguments(p) -> None:
    """Options of `rvehom sweep`."""
    p.add_argument("scene", metavar="SCENE.toml", help="scene file (see workflows/scenes/ and docs/fit.md)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder (manifest, cases/, summary.json)")
    p.add_argument("--ranks-per-case", type=int, default=1, metavar="N",
                   help="MPI ranks per case; the world is split into size/N groups (default 1)")
    p.add_argument("--keep-failed", action="store_true", help="do not retry cases that failed before")
    p.add_argument("--only", nargs="+", metavar="CASE_ID", default=None, help="run only these case ids")
    p.add_argument("--list", action="store_true", help="list the cases and their state, run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _list(scene, out) -> int:
    """Print the cases and whether a valid result exists."""
    from ..sweep import make_cases, result_path
    import json
    for c in make_cases(scene):
        p = result_path(out, c)
        try:
            st = json.loads(p.read_text()).get("status", "?")
        except (OSError, ValueError):
            st = "-"
        rate = f"{c.rate:>9}" if c.rate == "static" else f"{c.rate:9g}"
        t_end = "static" if c.t_end is None else f"{c.t_end:.3g} s"
        print(f"{c.id:40s} theta {c.theta_deg:7g} rate {rate} t_end {t_end}  [{st}]")
    return 0


def run(args) -> int:
    """Run or resume the sweep; exit 0 if every case is ok, 3 if some failed."""
    from ..sweep import load_scene, run_sweep
    scene = load_scene(args.scene)
    if args.list:
        return _list(scene, args.out)
    s = run_sweep(scene, args.out, ranks_per_case=args.ranks_per_case, keep_failed=args.keep_failed,
                  progress=not args.quiet, only=args.only)
    return 0 if not s["failed"] else 3
