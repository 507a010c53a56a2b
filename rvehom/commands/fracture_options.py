"""The `rvehom strength` options of discrete fracture and contact, and their FractureParams.

`add_fracture_arguments(parser)` adds the option group; `fracture_params_from_args(args)`
turns the parsed options into `rvehom.crack.hook.FractureParams`;
`fracture_params_from_table(table)` does the same for a sweep scene's `[fracture]` table
(the same option names, with or without their `fracture_`/`contact_` prefix).
"""

from __future__ import annotations

from ..crack.contact import ContactParams
from ..crack.hook import FractureParams
from ..errors import InputError

#: option dest -> (FractureParams or ContactParams, field) for the scene tables
TABLE_FIELDS = {
    "fracture_every": (FractureParams, "every"),
    "fracture_residual": (FractureParams, "residual"),
    "crack_output_every": (FractureParams, "output_every"),
    "contact_penalty": (ContactParams, "penalty_factor"),
    "contact_friction": (ContactParams, "friction"),
    "contact_tangential": (ContactParams, "tangential_ratio"),
    "contact_damping": (ContactParams, "damping"),
    "contact_search": (ContactParams, "search"),
    "contact_buffer": (ContactParams, "buffer"),
    "contact_search_every": (ContactParams, "search_every"),
}


def add_fracture_arguments(parser) -> None:
    """Add --fracture, --picture and the fracture/contact options to `rvehom strength`."""
    g = parser.add_argument_group("discrete fracture and contact (off unless --fracture)")
    g.add_argument("--fracture", action="store_true",
                   help="open failed facets (node duplication) and add penalty contact on them")
    g.add_argument("--picture", metavar="PNG", default=None,
                   help="write an off-screen picture of the deformed cracked cell over its damage")
    g.add_argument("--fracture-every", type=int, default=10, metavar="STEPS",
                   help="look for failed cells every k steps (default 10)")
    g.add_argument("--fracture-residual", type=float, default=1e-3, metavar="-",
                   help="a cell has failed when its residual strength is below this share of f_t")
    g.add_argument("--crack-dir", metavar="DIR", default=None,
                   help="write the opened facets as VTK line meshes (cracks_*.vtu + cracks.pvd)")
    g.add_argument("--crack-output-every", type=int, default=0, metavar="STEPS",
                   help="also write the crack line mesh every k steps (0: at insertion events)")
    g.add_argument("--contact-penalty", type=float, default=2.0, metavar="-",
                   help="normal penalty factor: p = factor * E / h (default 2)")
    g.add_argument("--contact-friction", type=float, default=0.3, metavar="-",
                   help="Coulomb friction coefficient (default 0.3)")
    g.add_argument("--contact-tangential", type=float, default=0.5, metavar="-",
                   help="tangential / normal penalty ratio (default 0.5)")
    g.add_argument("--contact-damping", type=float, default=0.1, metavar="-",
                   help="contact damping, fraction of critical per pair (default 0.1)")
    g.add_argument("--contact-search", action="store_true",
                   help="also search contact between non-partner crack faces (KD-tree buffer zone)")
    g.add_argument("--contact-buffer", type=float, default=0.5, metavar="H",
                   help="buffer-zone size of that search, in cell sizes (default 0.5)")
    g.add_argument("--contact-search-every", type=int, default=20, metavar="STEPS",
                   help="rebuild the search candidates at least every k steps (default 20)")


def fracture_params_from_args(args) -> FractureParams:
    """FractureParams (with ContactParams) from parsed add_fracture_arguments options."""
    cp = ContactParams(penalty_factor=args.contact_penalty, friction=args.contact_friction,
                       tangential_ratio=args.contact_tangential, damping=args.contact_damping,
                       search=bool(getattr(args, "contact_search", False)),
                       buffer=getattr(args, "contact_buffer", 0.5),
                       search_every=getattr(args, "contact_search_every", 20))
    return FractureParams(every=args.fracture_every, residual=args.fracture_residual,
                          output_every=args.crack_output_every, contact=cp)


def _table_dest(key: str) -> str:
    """The option dest a scene key names: itself, or with its fracture_/contact_ prefix added."""
    k = str(key).replace("-", "_")
    for cand in (k, f"fracture_{k}", f"contact_{k}"):
        if cand in TABLE_FIELDS:
            return cand
    allowed = sorted(TABLE_FIELDS) + sorted({d.split("_", 1)[1] for d in TABLE_FIELDS if d.startswith(("fracture_", "contact_"))})
    raise InputError("scene fracture key", key, f"one of {', '.join(allowed)}")


def fracture_params_from_table(table: dict) -> FractureParams:
    """FractureParams from a scene's [fracture] table (without `enabled`); defaults = the CLI's."""
    values: dict = {FractureParams: {}, ContactParams: {}}
    for key, value in table.items():
        cls, name = TABLE_FIELDS[_table_dest(key)]
        values[cls][name] = value
    return FractureParams(**values[FractureParams], contact=ContactParams(**values[ContactParams]))
