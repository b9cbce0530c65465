"""``./rattle map --workers N | --scheduler ADDRESS``: maps split into tiles over a Dask cluster.

Every point of a theoretical map (:func:`gear_rattle_analysis.maps.theory_map`) is computed on
its own (the closed form point by point, the simulation of Eq. 43 as a batch of independent
points per amplitude), so a map split into tiles of ``tile x tile`` grid points, each tile a
:func:`theory_map` of its sub-grid, and stitched together equals the map computed at once
(tested).  ``--stack NAME=START:STOP:N`` computes one map per value of a further parameter the
theory models (:data:`STACK_PARAMETERS`), all tiles of all maps on the cluster at once, and
writes each map plus one NPZ of the stack.  Without a cluster option nothing here imports Dask:
:func:`map_computer` then hands back :func:`theory_map` itself.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from .maps import AmplitudeMap, MapError, parse_range, theory_map

__all__ = ["STACK_PARAMETERS", "MAX_TILE", "MapComputer", "tile_slices", "map_computer", "parse_stack", "write_maps"]

#: further map parameters a stack may run over: name -> (rig block key or "alignment", unit)
STACK_PARAMETERS = {"damping": ("damping_nms_per_rad", "N m s/rad"), "inertia": ("driven_inertia_kgm2", "kg m^2"),
                    "backlash": ("backlash_rad", "rad"), "alignment": ("alignment", "rad")}
#: largest tile edge in grid points
MAX_TILE = 2000


def tile_slices(n_eps: int, n_phase: int, tile: int) -> list[tuple[slice, slice]]:
    """The tiles of an ``n_eps x n_phase`` grid, row-major, each at most ``tile x tile`` points."""
    return [(slice(i, min(i + tile, n_eps)), slice(k, min(k + tile, n_phase)))
            for i in range(0, n_eps, tile) for k in range(0, n_phase, tile)]


def _tile(args: tuple) -> AmplitudeMap:
    """One tile on a worker: :func:`theory_map` of the sub-grid."""
    return theory_map(*args)


class MapComputer:
    """Computes maps: here with :func:`theory_map` (no engine), or in tiles on a cluster."""

    def __init__(self, engine=None, tile: int = 32) -> None:
        self.engine = engine
        self.tile = tile

    def maps(self, variants: list, choices, eps: np.ndarray, phase: np.ndarray, *rest,
             progress: Callable[[int, int], None] | None = None) -> list[AmplitudeMap]:
        """One map per ``(rig, alignment_rad)`` of ``variants``; ``rest``: :func:`theory_map`'s arguments
        after the phases (rotation rate, method, interface, loss perturbation, periods)."""
        if self.engine is None:
            return [theory_map(rig, choices, psi, eps, phase, *rest, progress=progress) for rig, psi in variants]
        return _tiled_maps(self.engine, variants, choices, eps, phase, rest, self.tile, progress)


@contextlib.contextmanager
def map_computer(scheduler: str | None, workers: int | None, tile: int) -> Iterator[MapComputer]:
    """A :class:`MapComputer`: in this process without a cluster option (no Dask imported), else on
    the cluster (opened here, closed on exit)."""
    if not scheduler and workers is None:
        yield MapComputer()
        return
    from .errors import OptionError

    if not 1 <= tile <= MAX_TILE:
        raise OptionError("--tile", tile, f"expected a whole number in [1, {MAX_TILE}]")
    import sys

    from .campaign.engine import open_engine

    with open_engine(scheduler, workers) as engine:
        engine.announce(sys.stderr)
        yield MapComputer(engine, tile)


def _tiled_maps(engine, variants: list, choices, eps: np.ndarray, phase: np.ndarray, rest: tuple, tile: int,
                progress: Callable[[int, int], None] | None) -> list[AmplitudeMap]:
    from .campaign.engine import run_all

    slices = tile_slices(eps.size, phase.size, tile)
    calls = [(f"map-{v}-{t}", _tile, ((rig, choices, psi, eps[se], phase[sp], *rest),))
             for v, (rig, psi) in enumerate(variants) for t, (se, sp) in enumerate(slices)]
    tiles: dict[str, AmplitudeMap] = {}
    failures: dict[str, str] = {}
    run_all(engine, calls, retries=1, on_done=tiles.__setitem__, on_failed=failures.__setitem__,
            on_each=(lambda: progress(len(tiles) + len(failures), len(calls))) if progress else None)
    if failures:
        key, error = next(iter(failures.items()))
        raise RuntimeError(f"map tile {key} failed: {error}")
    maps = []
    for v, (rig, _) in enumerate(variants):
        amp = np.empty((eps.size, phase.size))
        ratio = np.empty_like(amp)
        for t, (se, sp) in enumerate(slices):
            amp[se, sp] = tiles[f"map-{v}-{t}"].amplitude_rad
            ratio[se, sp] = tiles[f"map-{v}-{t}"].h_ratio
        first = tiles[f"map-{v}-0"]
        maps.append(AmplitudeMap(eps, phase, amp, ratio, first.method, first.title, rig.backlash_rad))
    return maps


def parse_stack(text: str, rig, psi: float) -> tuple[str, np.ndarray, list]:
    """``NAME=START:STOP:N`` -> (name, values, [(rig, psi) per value]); refused in one line otherwise."""
    name, sep, grid = text.partition("=")
    if not sep or name not in STACK_PARAMETERS:
        raise MapError("--stack", text, f"expected NAME=START:STOP:N with NAME one of {', '.join(STACK_PARAMETERS)} "
                       "(the parameters the theoretical map depends on)")
    values = parse_range(grid, "--stack")
    key, _ = STACK_PARAMETERS[name]
    if key == "alignment":
        return name, values, [(rig, float(v)) for v in values]
    from .params import RigFileError, gear_rig_from_mapping

    variants = []
    for v in values:
        try:
            variants.append((gear_rig_from_mapping({**dataclasses.asdict(rig), key: float(v)}, "option --stack"), psi))
        except RigFileError as exc:
            raise MapError("--stack", text, exc.reason) from None
    return name, values, variants


def write_maps(maps: list[AmplitudeMap], stack: tuple | None, out_dir: Path, stem: str) -> list[Path]:
    """Each map's NPZ, CSV and PNG (``stem``, or ``stem_NAMEvalue`` in a stack) and the stack's NPZ."""
    from .maps import write_map

    if stack is None:
        return write_map(maps[0], out_dir, stem)
    name, values, _ = stack
    written = []
    for amap, value in zip(maps, values, strict=True):
        written += write_map(amap, out_dir, f"{stem}_{name}{value:g}")
    return written + [_write_stack(maps, name, values, out_dir, stem)]


def _write_stack(maps: list[AmplitudeMap], name: str, values: np.ndarray, out_dir: Path, stem: str) -> Path:
    """``stem_stack_NAME.npz``: the stack's axis and every map's amplitudes and H / H_crit (atomically)."""
    import os

    path = out_dir / f"{stem}_stack_{name}.npz"
    tmp = path.with_name(f".{path.stem}.partial.npz")
    with tmp.open("wb") as fh:
        np.savez(fh, parameter=name, unit=STACK_PARAMETERS[name][1], values=values, eps_rad=maps[0].eps_rad,
                 phase_rel_rad=maps[0].phase_rel_rad, amplitude_rad=np.stack([m.amplitude_rad for m in maps]),
                 h_over_h_crit=np.stack([m.h_ratio for m in maps]))
    os.replace(tmp, path)
    return path
