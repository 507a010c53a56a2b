"""Under mpirun -n 2: rvehom.cli._report prints a line every rank has once (rank 0), lines that
differ with their ranks, and a line only one rank has (the other is not in error) on that rank,
marked, after ERROR_GATHER_S. Case name in argv[1]."""

import sys
import time

from rvehom import cli

case = sys.argv[1]
cli.ERROR_GATHER_S = 0.5
comm = cli._error_comm()
assert comm is not None and comm.size == 2
if case == "same":
    cli._report(comm, "rvehom x: error: the same")
elif case == "differ":
    cli._report(comm, f"rvehom x: error: rank line {comm.rank}")
elif case == "one":
    if comm.rank == 1:
        cli._report(comm, "rvehom x: error: only here")
    else:
        time.sleep(1.5)             # not in error; then complete the barrier so the job ends cleanly
        comm.Ibarrier().Wait()
sys.stderr.flush()
