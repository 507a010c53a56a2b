"""Under mpirun -n 2: rvehom.cli._report prints a line every rank has once (rank 0), lines that
differ with their ranks, and a line only one rank has (the other is not in error: here stuck in a
collective) on that rank, marked, after ERROR_GATHER_S, then aborts the job. Case in argv[1]."""

import sys
from rvehom import cli

case = sys.argv[1]
cli.ERROR_GATHER_S = 0.5
comm = cli._error_comm()
assert comm is not None and comm.size == 2
if case == "same":
    cli._report(comm, "rvehom x: error: the same", 2)
elif case == "differ":
    cli._report(comm, f"rvehom x: error: rank line {comm.rank}", 2)
elif case == "one":
    from mpi4py import MPI
    if comm.rank == 1:
        cli._report(comm, "rvehom x: error: only here", 2)
    else:
        MPI.COMM_WORLD.barrier()    # not in error: waits for rank 1 forever (a hang before the abort)
sys.stderr.flush()
