"""Field files for ParaView: DOLFINx's own XDMF (+ HDF5) writer, and a reader for them. SI units.

    rvehom elastic ... --fields DIR     one file per load case: DIR/elastic_<case>.xdmf
    rvehom strength ... --fields DIR    a time series of the n_output rows: DIR/strength_stage<k>.xdmf
                                        (k: the mesh stage; a fractured run starts a new file after
                                        every split of its mesh)

Every file holds the mesh and, per frame, the functions

    u       m      total displacement (affine E (x - x0) + fluctuation), P1 (nodes)
    strain  -      small-strain tensor (tensor shears, eps12 = gamma12 / 2), 3x3, DG0 (cell)
    stress  Pa     Cauchy stress tensor, 3x3, DG0 (2D elastic: sigma33 of plane strain / stress;
                   2D strength: the 33 entry is not computed, 0)
    damage  -      tensile damage omega of the cell (strength only), DG0
    phase   -      the cell tag, 1 ceramic, 2 polymer, DG0

and DIR/fields.json lists the files, frames, times, units and the inputs (rvehom.provenance).

Why XDMF and not VTX (ADIOS2 .bp): this DOLFINx wheel has ADIOS2 (VTXWriter works), but neither
the `adios2` Python module nor the ADIOS2 C library, so nothing in the environment reads a .bp file
back; the HDF5 that XDMFFile writes is read here through the wheel's own libhdf5 C API (ctypes;
h5py is used when installed). ParaView opens the .xdmf (Xdmf3 reader). See docs/fields.md.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

import dolfinx_solver  # must precede dolfinx / petsc4py
import dolfinx
import dolfinx.io
import ufl

from .errors import InputError

FORMAT = "xdmf"
UNITS = {"u": "m", "strain": "-", "stress": "Pa", "damage": "-", "phase": "- (1 ceramic, 2 polymer)"}
#: Voigt index -> tensor index pair (the package's orders)
_VOIGT = {2: ((0, 0), (1, 1), (0, 1)), 3: ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))}


def check_fields_dir(path) -> Path:
    """The --fields folder (created); InputError when it is an existing file."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError("--fields", str(path), "a folder (created if missing)", "it is an existing file")
    return p


class FieldFile:
    """One XDMF file of one mesh: the mesh once, then frames of functions (collective)."""

    def __init__(self, comm, path, mesh):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = dolfinx.io.XDMFFile(comm, str(self.path), "w")
        self._f.write_mesh(mesh)
        self.times: list[float] = []

    def write(self, functions, t: float) -> None:
        """Write every Function (named) at time t (s)."""
        for f in functions:
            self._f.write_function(f, float(t))
        self.times.append(float(t))

    def close(self) -> None:
        self._f.close()


def _dg0(mesh, shape=()):
    return dolfinx.fem.functionspace(mesh, ("DG", 0, shape) if shape else ("DG", 0))


def phase_function(mesh, cell_tags) -> dolfinx.fem.Function:
    """DG0 cell tag (1 ceramic, 2 polymer) as a Function named 'phase'."""
    Q = _dg0(mesh)
    f = dolfinx.fem.Function(Q, name="phase")
    f.x.array[Q.dofmap.list[cell_tags.indices, 0]] = cell_tags.values
    f.x.scatter_forward()
    return f


def _interpolate(expr, space, name):
    f = dolfinx.fem.Function(space, name=name)
    f.interpolate(dolfinx.fem.Expression(expr, space.element.interpolation_points))
    return f


def _pad3(A, a33=0.0):
    """A 2x2 UFL tensor as 3x3 (XDMF and ParaView read 3x3 tensors), a33 in the (3, 3) entry."""
    return ufl.as_matrix([[A[0, 0], A[0, 1], 0.0], [A[1, 0], A[1, 1], 0.0], [0.0, 0.0, a33]])


def elastic_frames(rve, materials, u_list, plane: str = "strain") -> list[list[dolfinx.fem.Function]]:
    """Per load case [u, strain, stress, phase] from the total displacements u_list (Functions of
    one space on rve.mesh); strain and stress are the DG0 interpolation (the cell-centre value;
    exact for P1), 3x3 tensors also in 2D: plane strain eps33 = 0, sigma33 = lambda (eps11 + eps22);
    plane stress sigma33 = 0, eps33 = -nu/(1 - nu) (eps11 + eps22) (`materials` are then the
    plane-stress equivalent phases)."""
    from .elastic import material_fields
    mesh = rve.mesh
    d = mesh.geometry.dim
    lam, mu, _ = material_fields(rve, materials)
    T = _dg0(mesh, (3, 3))
    phase = phase_function(mesh, rve.cell_tags)
    P1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (d,)))
    out = []
    for u_in in u_list:
        # XDMF writes nodal data on the mesh's own (P1) nodes: a P2 solution is written at the vertices
        # (exact there); strain and stress come from the solution itself
        u = dolfinx.fem.Function(P1, name="u")
        if u_in.function_space.element.basix_element.degree == 1:
            u.x.array[:] = u_in.x.array
        else:
            u.interpolate(u_in)
        e = ufl.sym(ufl.grad(u_in))
        s = lam * ufl.tr(e) * ufl.Identity(d) + 2 * mu * e
        if d == 2 and plane == "strain":
            e, s = _pad3(e), _pad3(s, lam * ufl.tr(e))
        elif d == 2:                      # lam = lambda*: eps33 = -lambda tr(e) / (lambda + 2 mu) (3D lambda)
            e, s = _pad3(e, -lam / (2 * mu) * ufl.tr(e)), _pad3(s)
        out.append([u, _interpolate(e, T, "strain"), _interpolate(s, T, "stress"), phase])
    return out


def case_names(dim: int) -> list[str]:
    """Voigt names of the load cases: 2D 11, 22, 12; 3D 11, 22, 33, 23, 13, 12."""
    return [f"{i + 1}{j + 1}" for i, j in _VOIGT[dim]]


def write_elastic_fields(rve, materials, result, folder) -> dict:
    """One file per load case of an ElasticResult homogenised with keep_fields=True; returns the
    index block {format, files: [{file, case, times}], units, load} (collective)."""
    folder = check_fields_dir(folder)
    if not result.fields:
        raise InputError("fields", "none", "an ElasticResult of homogenise(..., keep_fields=True)")
    from .materials import in_plane
    names = case_names(result.dim)[: len(result.fields)]
    plane = getattr(result, "plane", "strain")
    files = []
    for name, funcs in zip(names, elastic_frames(rve, in_plane(materials, plane), result.fields, plane)):
        ff = FieldFile(rve.mesh.comm, folder / f"elastic_{name}.xdmf", rve.mesh)
        ff.write(funcs, 0.0)
        ff.close()
        files.append({"file": ff.path.name, "case": name, "times": ff.times})
    load = {"traction": "unit macro stress of the case (1 Pa): u in m/Pa, strain in 1/Pa, stress in Pa/Pa",
            }.get(result.bc, "unit macro strain of the case (engineering shear 1 for 12): u in m, stress in Pa")
    return {"format": FORMAT, "files": files, "units": UNITS, "fields": ["u", "strain", "stress", "phase"],
            "load": load, "bc": result.bc, "plane": plane if result.dim == 2 else None}


class StrengthFields:
    """A time series of the explicit model's fields, one frame per output row: wrap the curve writer
    (`write(row)` writes the row, then the frame at the row's time). A new file starts whenever the
    model's mesh changes (a fracture split): DIR/strength_stage<k>.xdmf. Collective."""

    def __init__(self, writer, model, folder):
        self.writer, self.model = writer, model
        self.folder = check_fields_dir(folder)
        self.files: list[dict] = []
        self._file = None
        self._mesh = None

    def _open(self):
        m = self.model
        if self._file is not None:
            self._file.close()
        k = len(self.files)
        self._file = FieldFile(m.comm, self.folder / f"strength_stage{k}.xdmf", m.mesh)
        self._mesh = m.mesh
        self._u = dolfinx.fem.Function(m.V, name="u")
        T, Q = _dg0(m.mesh, (3, 3)), _dg0(m.mesh)
        self._eps, self._sig = dolfinx.fem.Function(T, name="strain"), dolfinx.fem.Function(T, name="stress")
        self._dmg = dolfinx.fem.Function(Q, name="damage")
        self._phase = phase_function(m.mesh, m.rve.cell_tags)
        self._tdofs = T.dofmap.list[m.cells, 0]      # the DG0 block of each cell row
        self._qdofs = Q.dofmap.list[m.cells, 0]
        self.files.append({"file": self._file.path.name, "stage": k, "times": self._file.times,
                           "cells": int(m.comm.allreduce(m.nc))})

    def frame(self, t: float) -> None:
        """Write the current state as the frame of time t (s; the row's time t_n)."""
        m = self.model
        if self._mesh is not m.mesh:
            self._open()
        # the integrator's displacement is one step ahead of the row's stress state (t_n):
        # u(t_n) = u(t_n+1) - (t_n+1 - t_n) v(t_n+1/2), exact for the central-difference update
        u = m.full_displacement() - (m.t - t) * m.full_velocity()
        self._u.x.array[:] = u.ravel()
        d = m.dim
        for f, rows, shear in ((self._eps, m.eps, 0.5), (self._sig, m.sig, 1.0)):
            a = f.x.array.reshape(-1, 3, 3)
            for k, (i, j) in enumerate(_VOIGT[d]):
                v = rows[k] * (shear if i != j else 1.0)
                a[self._tdofs, i, j] = v
                a[self._tdofs, j, i] = v
            f.x.scatter_forward()
        self._dmg.x.array[self._qdofs] = m.damage_field()
        self._dmg.x.scatter_forward()
        self._file.write([self._u, self._eps, self._sig, self._dmg, self._phase], t)

    def write(self, row: dict) -> None:
        self.writer.write(row)
        self.frame(row["t"])

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self.writer.close()

    def index(self) -> dict:
        """The fields block of the result: format, files with their frames' times, units."""
        return {"format": FORMAT, "files": self.files, "units": UNITS,
                "fields": ["u", "strain", "stress", "damage", "phase"],
                "note": "u at the row's time t_n (one step back from the integrator's u); strain, "
                        "stress and damage: the cell values of t_n; 2D: the 33 entries are not computed (0)"}


# ---------------------------------------------------------------------------------------
# reading back

class _HDF5:
    """The few HDF5 C calls a reader needs, through the DOLFINx wheel's libhdf5 (ctypes)."""

    _lib = None

    @classmethod
    def lib(cls):
        if cls._lib is None:
            here = os.path.dirname(dolfinx_solver.__file__)
            cand = sorted(glob.glob(os.path.join(here, "lib", "libhdf5.so*")))
            if not cand:
                name = ctypes.util.find_library("hdf5")
                if name is None:
                    raise OSError("no libhdf5 found (neither in the DOLFINx wheel nor on the system)")
                cand = [name]
            lib = ctypes.CDLL(cand[0])
            hid, u64p = ctypes.c_int64, ctypes.POINTER(ctypes.c_uint64)
            lib.H5open()
            for n, args in (("H5Fopen", [ctypes.c_char_p, ctypes.c_uint, hid]),
                            ("H5Dopen2", [hid, ctypes.c_char_p, hid]), ("H5Dget_space", [hid]),
                            ("H5Dget_type", [hid])):
                getattr(lib, n).restype, getattr(lib, n).argtypes = hid, args
            lib.H5Sget_simple_extent_ndims.argtypes = [hid]
            lib.H5Sget_simple_extent_dims.argtypes = [hid, u64p, u64p]
            lib.H5Tget_class.argtypes = [hid]
            lib.H5Dread.argtypes = [hid, hid, hid, hid, hid, ctypes.c_void_p]
            for n in ("H5Dclose", "H5Sclose", "H5Tclose", "H5Fclose"):
                getattr(lib, n).argtypes = [hid]
            lib.double_t = hid.in_dll(lib, "H5T_NATIVE_DOUBLE_g").value
            lib.int64_t = hid.in_dll(lib, "H5T_NATIVE_LLONG_g").value
            cls._lib = lib
        return cls._lib

    @classmethod
    def read(cls, path: str, dataset: str) -> np.ndarray:
        try:
            import h5py
        except ImportError:
            h5py = None
        if h5py is not None:
            with h5py.File(path, "r") as f:
                return np.asarray(f[dataset])
        lib = cls.lib()
        fid = lib.H5Fopen(str(path).encode(), 0, 0)         # H5F_ACC_RDONLY, H5P_DEFAULT
        if fid < 0:
            raise OSError(f"cannot open the HDF5 file {path}")
        try:
            did = lib.H5Dopen2(fid, dataset.encode(), 0)
            if did < 0:
                raise OSError(f"no dataset {dataset} in {path}")
            sp, ty = lib.H5Dget_space(did), lib.H5Dget_type(did)
            nd = lib.H5Sget_simple_extent_ndims(sp)
            dims = (ctypes.c_uint64 * nd)()
            lib.H5Sget_simple_extent_dims(sp, dims, None)
            is_float = lib.H5Tget_class(ty) == 1                  # H5T_FLOAT
            a = np.empty(tuple(dims), np.float64 if is_float else np.int64)
            rc = lib.H5Dread(did, lib.double_t if is_float else lib.int64_t, 0, 0, 0, a.ctypes.data)
            lib.H5Tclose(ty)
            lib.H5Sclose(sp)
            lib.H5Dclose(did)
            if rc < 0:
                raise OSError(f"cannot read {dataset} from {path}")
            return a
        finally:
            lib.H5Fclose(fid)


def _data(item, folder: Path) -> np.ndarray:
    h5, dset = item.text.strip().split(":", 1)
    return _HDF5.read(str(folder / h5), dset)


def read_fields(path) -> dict:
    """Read an XDMF file written by FieldFile (any rank count) on one process:
    {'geometry': (n_nodes, gdim) m, 'topology': (n_cells, k), 'times': [s],
     'frames': [{name: array}]} with nodal arrays (n_nodes, 3 or 1) and cell arrays
    (n_cells, 9 or 1): vectors padded to 3 and tensors to 3x3 as XDMF stores them."""
    path = Path(path)
    folder = path.parent
    root = ET.parse(path).getroot()
    dom = root.find("Domain")
    mesh = dom.find("Grid[@GridType='Uniform']")
    geo = _data(mesh.find("Geometry/DataItem"), folder)
    topo = _data(mesh.find("Topology/DataItem"), folder)
    frames: dict[float, dict] = {}
    for coll in dom.findall("Grid[@GridType='Collection']"):
        for g in coll.findall("Grid"):
            t = float(g.find("Time").get("Value"))
            for a in g.findall("Attribute"):
                arr = _data(a.find("DataItem"), folder)
                frames.setdefault(t, {})[a.get("Name")] = arr if arr.ndim > 1 else arr[:, None]
    times = sorted(frames)
    return {"geometry": geo, "topology": topo, "times": times, "frames": [frames[t] for t in times]}
