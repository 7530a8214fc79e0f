"""Small checks shared by the simulator's constructors: each raises SimulationError."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SimulationError


def finite_vector(value: ArrayLike, length: int, name: str) -> NDArray[np.float64]:
    """`value` as a float64 vector of `length` finite numbers, or a SimulationError."""
    try:
        vector = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SimulationError(f"{name} must be {length} numbers, got {value!r}") from exc
    if vector.shape != (length,):
        raise SimulationError(f"{name} must be {length} numbers, got {vector.size}")
    if not np.all(np.isfinite(vector)):
        raise SimulationError(f"{name} contains NaN or inf: {vector.tolist()}")
    return vector


def finite_array(value: ArrayLike, name: str) -> NDArray[np.float64]:
    """`value` as a float64 array with no NaN or inf, or a SimulationError."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SimulationError(f"{name} must be numeric") from exc
    if not np.all(np.isfinite(array)):
        raise SimulationError(f"{name} contains NaN or inf")
    return array


def positive(value: float, name: str) -> float:
    """`value` as a finite positive float, or a SimulationError."""
    number = float(value)
    if not (np.isfinite(number) and number > 0):
        raise SimulationError(f"{name} must be positive, got {value}")
    return number
