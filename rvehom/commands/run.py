"""`rvehom run STUDY.toml -o DIR`: a whole study, mesh -> elastic -> sweep -> fit -> report, each
stage cached by the hash of its inputs (rvehom.study; the schema is in docs/study.md).

    rvehom run study.toml -o out/study             # runs what changed; out/study/study.json
    rvehom run study.toml -o out/study --dry-run   # lists the stages, estimated cells, steps, time
    mpirun -n 2 rvehom run study.toml -o out/study # the elastic solves and the sweep on 2 ranks
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def add_arguments(p) -> None:
    """Options of `rvehom run`."""
    p.add_argument("study", metavar="STUDY.toml", help="study file: [mesh], [materials], [elastic], [sweep], [fit], "
                                                      "[report] tables (docs/study.md)")
    p.add_argument("-o", "--out", required=True, metavar="DIR",
                   help="output folder: study.json, stages/, mesh/, elastic/, sweep/, fit/")
    p.add_argument("--dry-run", action="store_true",
                   help="list the stages that would run (or are cached) with estimated cells, steps and time; "
                        "run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    """Run (or plan) the study; exit 0 when every stage ran or was cached, 3 when a stage failed."""
    from mpi4py import MPI

    from ..report import study_report
    from ..study import format_plan, load_study, plan_study, run_study
    if Path(args.out).is_file():
        raise InputError("-o", args.out, "a folder (or a path where one can be made), not a file")
    study = load_study(args.study)
    comm = MPI.COMM_WORLD
    if args.dry_run:
        if comm.rank == 0:
            print(format_plan(plan_study(study, args.out, ranks=comm.size, report_available=True)))
        return 0
    doc = run_study(study, args.out, comm=comm, progress=not args.quiet, report=study_report)
    if comm.rank == 0:
        counts = {}
        for e in doc["stages"]:
            counts[e["status"]] = counts.get(e["status"], 0) + 1
        print(f"[run] {study.name}: " + ", ".join(f"{n} {k}" for k, n in counts.items())
              + f"; {doc['wall_s']:.1f} s -> {Path(args.out) / 'study.json'}")
    return 3 if any(e["status"] in ("failed", "blocked") for e in doc["stages"]) else 0
