"""Provenance and safe result files: every result records what produced it."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import re
import socket
import sys
from pathlib import Path

from . import __version__


def file_sha256(path) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_toml(path, name: str) -> tuple[dict, str]:
    """(content, SHA-256 of the bytes) of a TOML input file; InputError naming it (`name`) when it
    is missing or not valid TOML."""
    import tomllib

    from .errors import InputError
    p = Path(path)
    if not p.is_file():
        raise InputError(name, str(path), "an existing TOML file")
    raw = p.read_bytes()
    try:
        return tomllib.loads(raw.decode()), hashlib.sha256(raw).hexdigest()
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(name, str(path), "valid TOML", str(e)) from None


def machine_info() -> dict:
    """Host, CPU, core count, Python and key library versions (for benchmarks and results)."""
    info = {
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
    }
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from importlib import metadata
    for key, dist in (("dolfinx", "dolfinx-solver-real"), ("basix", "fenics-basix"),
                      ("ffcx", "fenics-ffcx"), ("ufl", "fenics-ufl"), ("numpy", "numpy"),
                      ("scipy", "scipy"), ("gmsh", "gmsh"), ("mpich", "mpich"), ("mpi4py", "mpi4py")):
        try:
            info[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    try:
        import dolfinx_solver  # noqa: F401
        from petsc4py import PETSc
        info["petsc"] = ".".join(map(str, PETSc.Sys.getVersion()))
    except Exception:  # noqa: BLE001 - informative only
        pass
    return info


def provenance(inputs: dict | None = None, ranks: int = 1) -> dict:
    """The 'inputs' block every result file carries: given inputs + version, ranks, time."""
    return {
        **(inputs or {}),
        "rvehom_version": __version__,
        "ranks": int(ranks),
        "command": " ".join(sys.argv),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def _default(o):
    try:
        import numpy as np
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
    except ImportError:
        pass
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "__dataclass_fields__"):
        import dataclasses
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_json(path, data: dict) -> Path:
    """Write JSON atomically (temporary name, then rename): never a half-written result."""
    return atomic_write_text(path, json.dumps(data, indent=2, default=_default) + "\n")


def atomic_write_text(path, text: str) -> Path:
    """Write a text file atomically (temporary name, then rename); on a write error (disk full,
    no permission) the temporary file is removed and an OSError naming the path is raised."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise OSError(e.errno, f"cannot write {path}: {e.strerror}") from None
    remove_stale_temporaries(path)
    return path


def remove_stale_temporaries(path: Path) -> None:
    """Remove the temporary files of earlier writes of `path` whose process is gone (a process
    killed with -9 between writing and renaming leaves one behind): no debris after a resume."""
    for old in path.parent.glob(f".{path.name}.tmp*"):
        digits = re.match(r"\d+", old.name.rsplit(".tmp", 1)[1])
        if digits is None:
            continue
        pid = int(digits.group())
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)                 # still running (another writer): leave it
        except ProcessLookupError:
            old.unlink(missing_ok=True)
        except PermissionError:
            pass
