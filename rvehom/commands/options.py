"""Option groups shared by the sub-commands, and their conversion to typed library values.

One set of names across commands (docs/cli.md): `--mesh FILE` or `--config NAME --vf VF`
(+ `--h`, `--h-ceramic`, `--side`) for the cell, `--materials TOML` and `--ceramic-E ...` for
the phases, `--bc` with one list of kinds, `--json FILE` for the result, `-o/--out` for the
main output, `--quiet` for no progress output.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..crack.contact import ContactParams
from ..errors import InputError
from ..crack.hook import FractureParams
from ..geometry import CONFIGS
from ..loading import BC_KINDS
from ..materials import MaterialSet, load_materials
from ..source import MeshSource

#: material fields on the command line and their units (also the TOML keys) and defaults text
MATERIAL_FIELDS = (("E", "Pa", "Young's modulus"), ("nu", "-", "Poisson ratio"),
                   ("rho", "kg/m^3", "density"), ("K_IC", "Pa m^0.5", "fracture toughness"),
                   ("f_t", "Pa", "tensile strength"), ("G_f", "N/m", "fracture energy (default from K_IC, eq 25)"),
                   ("f_c", "Pa", "compressive strength (default: compression never fails)"),
                   ("phi_deg", "deg", "friction angle of the compressive law (default 30)"),
                   ("G_c", "N/m", "crushing energy (default 100 G_f)"),
                   ("f_t_weibull_m", "-", "Weibull modulus of a per-tile f_t scatter (mean f_t; default: none, "
                    "uniform f_t)"))


def number(text: str) -> float:
    """argparse type for floats that also reads negative e-notation (e.g. -1e-9) as a value."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def length_or_auto(text: str):
    """argparse type for a length (m) or the key 'auto' (e.g. --refine-h)."""
    if text.strip().lower() == "auto":
        return "auto"
    return number(text)


def rate_or_static(text: str):
    """argparse type for a strain rate (1/s, a number > 0) or the quasi-static key 'static'."""
    if text.strip().lower() == "static":
        return "static"
    v = number(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a strain rate > 0 (1/s) or 'static', got {text!r}")
    return v


def add_mesh_source(p: argparse.ArgumentParser, required: bool = True) -> None:
    """--mesh FILE | --config NAME with --vf, --h, --h-ceramic, --side (m)."""
    src = p.add_mutually_exclusive_group(required=required)
    src.add_argument("--mesh", metavar="FILE", help="a periodic .msh following the tag contract")
    src.add_argument("--config", metavar="NAME", choices=CONFIGS,
                     help="build the cell with gmsh: " + ", ".join(CONFIGS) + " (with --vf)")
    p.add_argument("--vf", type=number, default=None, help="ceramic volume fraction for --config (0-1)")
    p.add_argument("--h", type=number, default=None, metavar="m", help="--config: mesh size in the polymer strips (m)")
    p.add_argument("--h-ceramic", type=number, default=None, metavar="m",
                   help="--config: largest ceramic cell size (m); below 2 M G_f/f_t^2 (0.42 mm for the paper's "
                        "ceramic) no cell needs the snap-back strength reduction")
    p.add_argument("--side", type=number, default=None, metavar="m", help="--config: cell side (m; default 0.0204)")
    p.add_argument("--h-corner", type=number, default=None, metavar="m",
                   help="--config: element size at the tiles' corners (m, <= --h; graded): the corners' stress "
                        "concentration sets the first cracking, resolve them for a mesh-independent strength")
    p.add_argument("--units", choices=sorted(MeshSource.UNITS), default="m",
                   help="--mesh: length unit of the file (default m; mm and um are scaled to metres)")


def add_mesh_cache(p: argparse.ArgumentParser) -> None:
    """--mesh-cache / --no-mesh-cache: the binary copy next to a --mesh file (rvehom.meshcache)."""
    p.add_argument("--mesh-cache", action=argparse.BooleanOptionalAction, default=None,
                   help="--mesh: keep and read a binary copy (with the partition) next to the file, keyed by its "
                        "SHA-256 (default: for 3D files of >= 200 000 cells; --no-mesh-cache: never read or write one)")


def mesh_cache_from_args(args) -> bool | None:
    """The rvehom.mesh.load cache argument of add_mesh_cache options (None: automatic)."""
    return getattr(args, "mesh_cache", None)


def mesh_source_from_args(args) -> MeshSource:
    """The MeshSource of add_mesh_source options."""
    if args.mesh and args.h_corner is not None:
        raise InputError("--h-corner", args.h_corner, "only with --config", "a mesh file keeps its own sizes")
    return MeshSource(file=args.mesh, config=args.config, vf=args.vf, h=args.h, h_ceramic=args.h_ceramic,
                      side=args.side, units=args.units, h_corner=args.h_corner)


def add_material_arguments(p: argparse.ArgumentParser) -> None:
    """--materials FILE and --ceramic-E/--polymer-nu/... (SI; defaults: the paper's Table 1)."""
    g = p.add_argument_group("materials (SI; defaults: paper Table 1, ceramic f_t 250 MPa)")
    g.add_argument("--materials", metavar="TOML", help="materials file with [ceramic]/[polymer] tables")
    defaults = MaterialSet()
    for phase in ("ceramic", "polymer"):
        base = getattr(defaults, phase)
        for f, unit, what in MATERIAL_FIELDS:
            val = getattr(base, f, None)
            dflt = "none" if val is None else f"{val:g}"
            g.add_argument(f"--{phase}-{f}", type=number, default=None, metavar=unit, dest=f"{phase}_{f}",
                           help=f"{phase} {what} ({unit}; default {dflt})")
    g.add_argument("--strength-seed", type=int, default=None, metavar="INT",
                   help="seed of the per-tile f_t draw of a phase with f_t_weibull_m (default 0)")


def materials_from_args(args) -> MaterialSet:
    """The MaterialSet of add_material_arguments options."""
    ov = {ph: {f: getattr(args, f"{ph}_{f}", None) for f, _, _ in MATERIAL_FIELDS} for ph in ("ceramic", "polymer")}
    for ph in ov:                            # one seed for every phase's draw (each phase its own stream)
        ov[ph]["strength_seed"] = getattr(args, "strength_seed", None)
    return load_materials(getattr(args, "materials", None), ov, override_name="--{phase}-{key}")


def add_bc(p: argparse.ArgumentParser, kinds=BC_KINDS) -> None:
    """--bc with the package's one list of boundary-condition kinds."""
    p.add_argument("--bc", choices=BC_KINDS, default="periodic",
                   help="boundary conditions: " + ", ".join(kinds) + " (default periodic)")


def add_rate_or_static(p: argparse.ArgumentParser, default_rate: float = 100.0) -> None:
    """--rate (1/s) or --static (the quasi-static path, rvehom.static); rate_from_args refuses both."""
    p.add_argument("--rate", type=number, default=None, metavar="1/s",
                   help=f"strain rate (default {default_rate:g} s^-1; not with --static)")
    p.add_argument("--static", action="store_true",
                   help="quasi-static strength: no mass, no inertia (rvehom.static; not with --rate)")
    p.set_defaults(_default_rate=default_rate)


def rate_from_args(args) -> float:
    """The strain rate of add_rate_or_static options (InputError for --rate with --static)."""
    if args.static and args.rate is not None:
        raise InputError("--rate", args.rate, "no --rate with --static", "a static run has no strain rate")
    return float(args.rate) if args.rate is not None else float(args._default_rate)


def add_common_outputs(p: argparse.ArgumentParser, json_help: str) -> None:
    """--json FILE and --quiet."""
    p.add_argument("--json", metavar="FILE", default=None, help=json_help)
    p.add_argument("--quiet", action="store_true", help="no progress output")


def add_fields(p: argparse.ArgumentParser, what: str) -> None:
    """--fields DIR: field files for ParaView (XDMF + HDF5, docs/fields.md)."""
    p.add_argument("--fields", metavar="DIR", default=None,
                   help=f"write the fields (total displacement, strain, stress, damage, phase tags) {what} "
                        "as XDMF + HDF5 files for ParaView into DIR, with DIR/fields.json (docs/fields.md)")


def check_fields_folder(path) -> None:
    """Refuse, before anything is computed, a --fields DIR that is an existing file or cannot be written."""
    if path is None:
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError("--fields", str(path), "a folder (created if missing)", "it is an existing file")
    if not _writable_folder(p):
        raise InputError("--fields", str(path), "a writable folder", f"{p} cannot be created or written")


def add_plane(p: argparse.ArgumentParser) -> None:
    """--plane strain|stress for a 2D cell."""
    p.add_argument("--plane", choices=("strain", "stress"), default="strain",
                   help="2D cell: plane strain (default, the paper's) or plane stress (sigma33 = 0: the phases' "
                        "reduced in-plane moduli, lambda* = 2 lambda mu / (lambda + 2 mu))")


def add_fracture_arguments(parser: argparse.ArgumentParser, outputs: bool = True, search: bool = True) -> None:
    """--fracture, --picture and the fracture/contact options of `rvehom strength` (outputs=False:
    without --picture, --crack-dir, --crack-output-every; search=False: without --contact-search*)."""
    g = parser.add_argument_group("discrete fracture and contact (off unless --fracture)")
    g.add_argument("--fracture", action="store_true",
                   help="open failed facets (node duplication) and add penalty contact on them")
    if outputs:
        g.add_argument("--picture", metavar="PNG", default=None,
                       help="write an off-screen picture of the deformed cracked cell over its damage")
    g.add_argument("--fracture-every", type=int, default=10, metavar="STEPS",
                   help="look for failed cells every k steps (default 10)")
    g.add_argument("--fracture-residual", type=number, default=1e-3, metavar="-",
                   help="a cell has failed when its residual strength is below this share of f_t (default 1e-3)")
    if outputs:
        g.add_argument("--crack-dir", metavar="DIR", default=None,
                       help="write the opened facets as VTK line meshes (cracks_*.vtu + cracks.pvd)")
        g.add_argument("--crack-output-every", type=int, default=0, metavar="STEPS",
                       help="also write the crack line mesh every k steps (0: at insertion events)")
    g.add_argument("--contact-penalty", type=number, default=2.0, metavar="-",
                   help="normal penalty factor: p = factor * E / h (default 2)")
    g.add_argument("--contact-friction", type=number, default=0.3, metavar="-",
                   help="Coulomb friction coefficient (default 0.3)")
    g.add_argument("--contact-tangential", type=number, default=0.5, metavar="-",
                   help="tangential / normal penalty ratio (default 0.5)")
    g.add_argument("--contact-damping", type=number, default=0.1, metavar="-",
                   help="contact damping, fraction of critical per pair (default 0.1)")
    if search:
        g.add_argument("--contact-search", action="store_true",
                       help="also search contact between non-partner crack faces (KD-tree buffer zone)")
        g.add_argument("--contact-buffer", type=number, default=0.5, metavar="H",
                       help="buffer-zone size of that search, in cell sizes (default 0.5)")
        g.add_argument("--contact-search-every", type=int, default=20, metavar="STEPS",
                       help="rebuild the search candidates at least every k steps (default 20)")


def fracture_params_from_args(args):
    """FractureParams (with ContactParams) of add_fracture_arguments options; None without --fracture."""
    if not args.fracture:
        return None
    d = ContactParams()
    cp = ContactParams(penalty_factor=args.contact_penalty, friction=args.contact_friction,
                       tangential_ratio=args.contact_tangential, damping=args.contact_damping,
                       search=getattr(args, "contact_search", d.search), buffer=getattr(args, "contact_buffer", d.buffer),
                       search_every=getattr(args, "contact_search_every", d.search_every))
    return FractureParams(every=args.fracture_every, residual=args.fracture_residual,
                          output_every=getattr(args, "crack_output_every", 0), contact=cp)



def check_outputs(outputs: dict, inputs: dict) -> None:
    """Refuse, before anything is computed, an output that is an input file or another output
    (resolved paths), or whose folder cannot be created or written. Values may be None (unused)."""
    seen = {}
    ins = {Path(v).resolve(): k for k, v in inputs.items() if v}
    for name, p in outputs.items():
        if not p:
            continue
        r = Path(p).resolve()
        if r in ins:
            raise InputError(name, str(p), f"a file other than the input {ins[r]}", "it would overwrite it")
        if r in seen:
            raise InputError(name, str(p), f"a file other than {seen[r]}", "two outputs on one file")
        seen[r] = name
        if r.is_dir():
            raise InputError(name, str(p), "a file path, not a folder")
        if not _writable_folder(r.parent):
            raise InputError(name, str(p), "a path in a writable folder", f"{r.parent} cannot be created or written")


def with_option_names(build):
    """build() with an InputError about a library field (e.g. dt_factor) renamed to its option
    (--dt-factor), so the message names what the user typed."""
    try:
        return build()
    except InputError as e:
        if e.name.startswith("-") or " " in e.name:
            raise
        raise InputError("--" + e.name.replace("_", "-"), e.value, e.allowed, e.hint) from None


def _writable_folder(d: Path) -> bool:
    """True when the folder exists or can be created and a file can be created in it (a real
    probe: permission bits say nothing for root or on read-only file systems)."""
    import tempfile
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".rvehom-probe-"):
            pass
        return True
    except OSError:
        return False
