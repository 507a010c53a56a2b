"""Errors meant for people: they name the input, its value and the allowed range."""


class InputError(ValueError):
    """A user input is outside what rvehom can do; the message says what and why."""

    def __init__(self, name: str, value, allowed: str, hint: str = ""):
        self.name, self.value, self.allowed, self.hint = name, value, allowed, hint
        msg = f"{name} = {value!r} is not allowed: expected {allowed}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class MeshCheckError(ValueError):
    """A mesh file failed a load check (tags, periodicity, quality)."""

    def __init__(self, path, problem: str):
        self.path, self.problem = str(path), problem
        super().__init__(f"mesh {path}: {problem}")


class SimulationError(RuntimeError):
    """A run stopped for a numerical reason (instability, blow-up); history is kept."""


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False, hi_open: bool = False) -> float:
    """Return float(value) if lo <= value <= hi (open ends optional), else raise InputError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(name, value, "a number") from None
    import math
    bad = not math.isfinite(v)
    if lo is not None:
        bad |= (v <= lo) if lo_open else (v < lo)
    if hi is not None:
        bad |= (v >= hi) if hi_open else (v > hi)
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
        raise InputError(name, value, f"a finite number in {rng}")
    return v
