"""Type stubs of the compiled module ``jeans._jeans`` (re-exported by ``jeans``)."""

import os
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Tuple, Union, overload

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike

__version__: str
KERNELS: list[str]

_Floats = npt.ArrayLike

def gravity(
    pos: _Floats,
    mass: _Floats,
    softening: Optional[Union[float, _Floats]] = None,
    order: int = 5,
    theta: float = 0.55,
    tolerance: Optional[float] = None,
    G: float = 1.0,
    threads: int = 0,
    precision: str = "double",
    leaf_size: Optional[int] = None,
) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """FMM gravity: (accel (N, 3), potential (N,)); softening is Plummer-equivalent;
    precision "double" or "mixed" (near leaf pairs in float32); leaf_size: FMM leaves
    (default 32, 64 for mixed)."""

def gravity_direct(
    pos: _Floats,
    mass: _Floats,
    softening: Optional[Union[float, _Floats]] = None,
    G: float = 1.0,
    threads: int = 0,
) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Direct-sum gravity (the reference): (accel (N, 3), potential (N,))."""

def density(
    pos: _Floats,
    mass: _Floats,
    kernel: str = "wendland_c2",
    eta: Optional[float] = None,
    box: Optional[Union[float, Sequence[float]]] = None,
    bias_correction: bool = True,
    threads: int = 0,
) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """SPH summation density and smoothing length: (rho (N,), h (N,)), support 2h."""

@overload
def neighbours(
    pos: _Floats,
    k: int,
    radius: None = None,
    box: Optional[Union[float, Sequence[float]]] = None,
    threads: int = 0,
) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """The k nearest others: (distances (N, k), indices (N, k)), nearest first."""

@overload
def neighbours(
    pos: _Floats,
    k: None = None,
    *,
    radius: float,
    box: Optional[Union[float, Sequence[float]]] = None,
    threads: int = 0,
) -> Tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """All others with r < radius, CSR: (indptr (N+1,), indices, distances)."""

def smooth(
    pos: _Floats,
    mass: _Floats,
    field: _Floats,
    operator: str = "value",
    h: Optional[_Floats] = None,
    rho: Optional[_Floats] = None,
    kernel: str = "wendland_c2",
    box: Optional[Union[float, Sequence[float]]] = None,
    form: str = "difference",
    threads: int = 0,
) -> npt.NDArray[np.float64]:
    """SPH value ("value"), "gradient", "divergence" or "curl" of a particle field."""

def ics_plummer(n: int, mass: float = 1.0, a: float = 1.0, r_max: float = 100.0, seed: int = 1) -> dict[str, npt.NDArray[np.float64]]: ...
def ics_uniform_sphere(n: int, mass: float = 1.0, radius: float = 1.0, seed: int = 1) -> dict[str, npt.NDArray[np.float64]]: ...
def ics_gas_sphere(kind: str, n: int, u0: float = 0.05, seed: int = 1) -> dict[str, npt.NDArray[np.float64]]: ...

_Params = Union[str, "os.PathLike[str]", Mapping[str, Mapping[str, Any]], None]

class Simulation:
    def __init__(self, params: _Params = None, threads: Optional[int] = None) -> None: ...
    @staticmethod
    def from_arrays(
        pos: ArrayLike,
        vel: ArrayLike,
        mass: ArrayLike,
        u: Optional[ArrayLike] = None,
        h: Optional[ArrayLike] = None,
        ids: Optional[Sequence[int]] = None,
        box: Union[float, Sequence[float], None] = None,
        sinks: Optional[Mapping[str, ArrayLike]] = None,
        params: _Params = None,
        threads: Optional[int] = None,
    ) -> "Simulation": ...
    @staticmethod
    def resume(path: Union[str, "os.PathLike[str]"], threads: Optional[int] = None) -> "Simulation": ...
    def step(self, until: Optional[float] = None) -> dict[str, Any]: ...
    def run(
        self,
        until: Optional[float] = None,
        max_steps: Optional[int] = None,
        callback: Optional[Callable[[dict[str, Any]], Optional[bool]]] = None,
        every: int = 1,
    ) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def steps(self) -> int: ...
    @property
    def synchronised(self) -> bool: ...
    @property
    def parameters(self) -> str: ...
    @property
    def gas(self) -> dict[str, npt.NDArray[Any]]: ...
    @property
    def collisionless(self) -> dict[str, npt.NDArray[Any]]: ...
    @property
    def sinks(self) -> dict[str, npt.NDArray[Any]]: ...
    def budget(self) -> dict[str, Any]: ...
    def write_snapshot(self, path: Union[str, "os.PathLike[str]"]) -> None: ...
    def checkpoint(self, path: Union[str, "os.PathLike[str]"]) -> None: ...

def render(
    pos: _Floats,
    mass: _Floats,
    h: _Floats,
    quantity: str = "column_density",
    field: Optional[_Floats] = None,
    axis: str = "z",
    width: Optional[float] = None,
    resolution: int = 512,
    center: Optional[Sequence[float]] = None,
    kernel: str = "wendland_c2",
    box: Optional[Union[float, Sequence[float]]] = None,
    mass_fraction: float = 0.9,
    range: Optional[Tuple[float, float]] = None,
    save: Optional[Union[str, "os.PathLike[str]"]] = None,
    title: Optional[str] = None,
    return_extent: bool = False,
    threads: int = 0,
) -> Any:
    """jeans render's picture of particles: image (ny, nx), row 0 at the top [, extent]."""

def render_snapshot(
    path: Union[str, "os.PathLike[str]"],
    quantity: str = "column_density",
    axis: str = "z",
    width: Optional[float] = None,
    resolution: int = 512,
    center: Optional[Sequence[float]] = None,
    mass_fraction: float = 0.9,
    mu: float = 2.33,
    range: Optional[Tuple[float, float]] = None,
    save: Optional[Union[str, "os.PathLike[str]"]] = None,
    return_extent: bool = False,
    threads: int = 0,
) -> Any:
    """The map `jeans render PATH` draws (save: the same PNG bytes) [, extent]."""

def read_snapshot(path: Union[str, "os.PathLike[str]"]) -> dict[str, Any]:
    """The gas of a snapshot: pos, mass, h (support 2h), u, time, box, kernel."""

def ics_turbulent_cloud(
    particles: int = 30000,
    mass: float = 1.0,
    radius: float = 1.0,
    virial_parameter: float = 2.0,
    spectral_index: float = 4.0,
    solenoidal_fraction: float = 1.0,
    turbulence_grid: int = 64,
    omega: float = 0.0,
    seed: int = 1,
    G: float = 1.0,
    u: float = 0.0,
    threads: int = 0,
) -> dict[str, npt.NDArray[np.float64]]: ...

def validate(
    problem: str,
    n: Optional[int] = None,
    bins: Optional[int] = None,
    viscosity_switch: str = "constant",
    out_dir: Optional[Union[str, "os.PathLike[str]"]] = None,
    threads: int = 0,
) -> Dict[str, Any]:
    """A problem of jeans validate: {problem, n, checks: [{name, value, tolerance, why,
    passed}], summary, figures}; figures written to out_dir if given."""
