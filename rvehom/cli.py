"""The `rvehom` command: one sub-command per stage; `rvehom run` for a study.

`rvehom COMMAND --help` lists every option with its unit and default.
"""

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

#: sub-command name -> (one line for `rvehom --help`, its longer description); the module
#: rvehom.commands.<name> exposes add_arguments(p) and run(args)
COMMANDS = {
    "mesh": ("build a periodic cell (gmsh) or check any .msh",
             "Build a periodic unit-cell mesh, or check any .msh against the tag contract"),
    "elastic": ("implicit homogenisation: C*, E*, nu*, bounds",
                "Implicit periodic homogenisation: C*, E*, nu* beside the bounds"),
    "strength": ("one explicit strength run: curve.csv, peak.json",
                 "Explicit dynamic pass with Rankine/rotating-crack softening: curve and peak"),
    "sweep": ("many strength runs (angles x rates), resumable",
              "Many strength runs (angles x rates) over MPI sub-communicators, resumable"),
    "fit": ("yield surface, Mohr-Coulomb fit, DIF, cards",
            "Yield surface, Modified Mohr-Coulomb + Rankine fit, DIF table, material cards"),
    "layer": ("a layer of NX x NY cells: resolved vs homogenised (card)",
              ("A 2D layer of NX x NY cells two ways (tiled RVE mesh vs coarse mesh with the homogenised law "
               "of a card): tension, three-point bending or an impulse; errors and the speed-up")),
    "run": ("a whole study.toml, stages cached by input hash",
            "A whole study (mesh -> elastic -> sweep -> fit -> report) from one TOML file; each stage "
            "is cached by the hash of its inputs, so a re-run does only what changed"),
    "demo": ("the main job on the embedded default scene",
             "The main job on the embedded default scene: mesh, elastic, one strength run with fracture"),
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
    p = Parser(prog="rvehom", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"rvehom {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", title="sub-commands")
    for name, (line, help_) in COMMANDS.items():
        mod = importlib.import_module(f"rvehom.commands.{name}")
        sp = sub.add_parser(name, help=line, description=help_)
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
