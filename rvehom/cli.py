"""The `rvehom` command: one sub-command per stage (mesh, elastic, strength, demo)."""

from __future__ import annotations

import os

# one BLAS thread per MPI rank: OpenBLAS worker threads spinning beside the explicit step
# slowed it ~5x on a loaded 2-core machine (bench/RESULTS.md "Explicit"); override by env
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import importlib
import re
import sys

from .errors import InputError, MeshCheckError, SimulationError

#: sub-command name -> module in rvehom.commands exposing add_arguments(p) and run(args)
COMMANDS = {
    "mesh": "Build a periodic unit-cell mesh, or check any .msh against the tag contract",
    "elastic": "Implicit periodic homogenisation: C*, E*, nu*",
    "strength": "Explicit dynamic pass with Rankine/rotating-crack softening: curve and peak",
    "sweep": "Many strength runs (angles x rates) over MPI sub-communicators, resumable",
    "fit": "Yield surface, Modified Mohr-Coulomb + Rankine fit, DIF table, material cards",
    "demo": "The main job on the embedded default scene",
}


class Parser(argparse.ArgumentParser):
    """argparse that also reads negative numbers in e-notation (-1e-9) as values, not options."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

    def error(self, message):
        """One line (no usage block): what is wrong and where the options are listed."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available sub-command."""
    from . import __version__
    p = Parser(prog="rvehom", description=__doc__)
    p.add_argument("--version", action="version", version=f"rvehom {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for name, help_ in COMMANDS.items():
        mod = importlib.import_module(f"rvehom.commands.{name}")
        sp = sub.add_parser(name, help=help_, description=help_)
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def main(argv=None) -> int:
    """Entry point: parse, run, and turn errors into one clear line: exit 2 bad input, 3 numerical
    stop (what was written is kept), 4 a file could not be written (disk full, permissions)."""
    args = build_parser().parse_args(argv)
    try:
        rc = args._run(args)
    except (InputError, MeshCheckError) as e:
        print(f"rvehom {args.command}: error: {e}", file=sys.stderr)
        return 2
    except SimulationError as e:
        print(f"rvehom {args.command}: stopped: {e}", file=sys.stderr)
        return 3
    except OSError as e:             # disk full, permissions: whole rows / no temp files are left
        print(f"rvehom {args.command}: error: {e}", file=sys.stderr)
        return 4
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
