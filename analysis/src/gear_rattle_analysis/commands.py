"""The analysis commands' work, behind ``./rattle map`` and ``./rattle analyse`` (:mod:`.cli` parses).

Every option is checked before anything is computed or written; bad input raises a
:class:`~gear_rattle_analysis.errors.BadInputError` (one line naming the file or option, the field
and the value), which :func:`gear_rattle_analysis.cli.main` prints with exit status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from .discrepancy.thresholds import MIN_RUNS
from .errors import OptionError

# steady periods simulated per run and model (--model-periods): a mean needs a few; more than this many only
# costs time (the prediction's mean settles within tens of periods)
MODEL_PERIODS_RANGE = (2, 10_000)
# most periods simulated per map point (--periods); the fewest is maps.MIN_MAP_PERIODS
MAX_MAP_PERIODS = 100_000

__all__ = ["MIN_RUNS", "MODEL_PERIODS_RANGE", "MAX_MAP_PERIODS", "Progress", "output_dir", "cmd_map", "cmd_analyse"]



class Progress:
    """A progress bar on stderr (tqdm) that stays quiet when asked to."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar = None
        self.stage = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet:
            return
        from tqdm import tqdm

        if stage != self.stage:
            if self.bar is not None:
                self.bar.close()
            self.bar = tqdm(total=total, desc=f"{stage:<24}", file=sys.stderr, leave=True, dynamic_ncols=True)
            self.stage = stage
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _alignment(text: str, rig) -> float:
    from .maps import ALIGNMENTS, MapError

    if text.upper() in ALIGNMENTS:
        return ALIGNMENTS[text.upper()]
    if text.lower() == "rig":
        if rig.alignment_rad is None:
            raise MapError("--alignment", "rig", "the rig file's alignment_rad is null")
        return rig.alignment_rad
    try:
        value = float(text)
    except ValueError:
        raise MapError("--alignment", text, "expected A, B, C, rig or a number in rad") from None
    if not (math.isfinite(value) and abs(value) <= 2.0 * math.pi):
        raise MapError("--alignment", text, "expected a finite alignment Psi in [-2 pi, 2 pi] rad")
    return value


def output_dir(option_value: str, option: str) -> Path:
    """``--out`` as a directory path: refused when it, or the first of its parents that exists, is no directory."""
    out = Path(option_value)
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                what = "names an existing file" if p == out else f"lies under {str(p)!r}, which is not a directory"
                raise OptionError(option, option_value, f"{what}: expected a directory (created if missing)")
            break
    return out


def _whole_number_option(value: int, option: str, bounds: tuple[int, int]) -> int:
    if not (bounds[0] <= value <= bounds[1]):
        raise OptionError(option, value, f"expected a whole number in [{bounds[0]}, {bounds[1]}]")
    return value


def _rotation_hz(value: float, max_rotation_hz: float) -> float:
    from .maps import MapError

    if not (math.isfinite(value) and 0.0 < value <= max_rotation_hz):
        raise MapError("--rotation-hz", value,
                       f"expected a finite rotation rate in (0, {max_rotation_hz:g}] Hz (the rig file's drive.max_rotation_hz)")
    return value


def _loss_perturbation(text: str | None) -> tuple[float, float] | None:
    from .maps import MapError

    if not text:
        return None
    try:
        s, v = (float(p) for p in text.split(","))
    except ValueError:
        raise MapError("--sv", text, "expected S_RAD,V_RAD_PER_S") from None
    if not (math.isfinite(s) and math.isfinite(v)):
        raise MapError("--sv", text, "expected finite S_RAD,V_RAD_PER_S")
    return s, v


def cmd_map(args: argparse.Namespace) -> int:
    from .maps import MIN_MAP_PERIODS, MapError, check_grid_size, parse_range
    from .params import load_rig

    # every option is checked before anything is computed or written
    out = output_dir(args.out, "--out")
    config = load_rig(args.rig)
    psi = _alignment(args.alignment, config.rig)
    check_grid_size(args.eps, "--eps", args.phase, "--phase")
    eps = parse_range(args.eps, "--eps")
    phase = parse_range(args.phase, "--phase")
    if eps.min() < 0 or eps.max() > config.drive.max_eps_rad:
        raise MapError("--eps", args.eps, f"amplitudes must lie in [0, {config.drive.max_eps_rad}] rad")
    sv = _loss_perturbation(args.sv)
    rotation_hz = _rotation_hz(args.rotation_hz, config.drive.max_rotation_hz)
    if args.method in ("simulation", "both"):
        _whole_number_option(args.periods, "--periods", (MIN_MAP_PERIODS, MAX_MAP_PERIODS))
    methods = ["closed_form", "simulation"] if args.method == "both" else [args.method]
    from .map_tiles import map_computer, parse_stack, write_maps

    stack = parse_stack(args.stack, config.rig, psi) if args.stack else None
    prog = Progress(args.quiet)
    written = []
    with map_computer(args.scheduler, args.workers, args.tile) as computer:
        for m in methods:
            t0 = time.perf_counter()
            maps = computer.maps(stack[2] if stack else [(config.rig, psi)], config.model, eps, phase, rotation_hz, m,
                                 args.interface, sv if m == "closed_form" else None, args.periods,
                                 progress=lambda i, n, m=m: prog(f"map {m}", i, n))
            stem = f"map_{m}_psi{psi:.3f}" + (f"_S{sv[0]:g}_V{sv[1]:+g}" if sv and m == "closed_form" else "")
            written += write_maps(maps, stack, out, stem)
            prog.close()
            prog.stage = None
            print(f"{m}: " + (f"{len(maps)} maps of " if stack else "") + f"{eps.size} x {phase.size} points in "
                  f"{time.perf_counter() - t0:.2f} s", file=sys.stderr)
    for p in written:
        print(p)
    return 0


def cmd_analyse(args: argparse.Namespace) -> int:
    from .discrepancy import analyse_runs
    from .inputs import load_measurements
    from .params import ModelChoices
    from .report import write_report

    t0 = time.perf_counter()
    out = output_dir(args.out, "--out")
    _whole_number_option(args.model_periods, "--model-periods", MODEL_PERIODS_RANGE)
    rig = None
    if args.rig:
        from .params import load_rig

        rig = load_rig(args.rig).rig
    data = load_measurements(Path(args.input), rig)
    if len(data.runs) < MIN_RUNS:
        from .inputs import InputError

        raise InputError(str(args.input), "runs", len(data.runs),
                         f"the analysis needs at least {MIN_RUNS} runs (each half of them is predicted from a model "
                         "identified on the other half: fewer leave a fold without training runs)")
    for note in data.notes:
        print(f"rattle analyse: note: {note}", file=sys.stderr)
    prog = Progress(args.quiet)
    result = analyse_runs(data.runs, data.rig, ModelChoices(), n_steady_periods=args.model_periods, progress=prog)
    prog.close()
    result.notes[:0] = data.notes
    js = write_report(result, out, str(args.input))
    dt = time.perf_counter() - t0
    print(f"cause: {js['cause']}  gain: {js['gain']:.3f}  "
          f"error baseline {1e3 * js['error_baseline_rad']:.3f} mrad -> extended {1e3 * js['error_extended_rad']:.3f} "
          f"mrad  ({len(data.runs)} runs, {dt:.1f} s)", file=sys.stderr)
    print(out / "report.json")
    print(out / "report.md")
    return 0
