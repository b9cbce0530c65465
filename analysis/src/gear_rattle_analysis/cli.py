"""``./rattle map``, ``./rattle analyse`` and ``./rattle campaign``: the analysis commands (no ROS needed).

Errors in user input (rig files, run-sets, bags, options) end in one line naming the file,
the field and the value, and exit status 2; nothing partial is left looking complete.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from .errors import BadInputError, value_text

# fewest runs `rattle analyse` accepts: two folds of two, each predicted from the other
MIN_RUNS = 4
# steady periods simulated per run and model (--model-periods): a mean needs a few; more than this many only
# costs time (the prediction's mean settles within tens of periods)
MODEL_PERIODS_RANGE = (2, 10_000)
# most periods simulated per map point (--periods); the fewest is maps.MIN_MAP_PERIODS
MAX_MAP_PERIODS = 100_000

__all__ = ["OptionError", "main"]


class OptionError(BadInputError, ValueError):
    """A command-line option out of its range: ``"option <--name> = <value>: <reason>"``."""

    def __init__(self, option: str, value: object, reason: str) -> None:
        super().__init__(f"option {option}", option, value, reason,
                         message=f"option {option} = {value_text(value)}: {reason}")


class _Progress:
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


def _output_dir(option_value: str, option: str) -> Path:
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
    out = _output_dir(args.out, "--out")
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
    prog = _Progress(args.quiet)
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
    out = _output_dir(args.out, "--out")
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
    prog = _Progress(args.quiet)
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


def cmd_analyse_inputs(args: argparse.Namespace) -> int:
    """One input and no cluster option: :func:`cmd_analyse`; else many inputs (:mod:`.batch`)."""
    from .batch import analyse_many, is_plain_single

    if not is_plain_single(args):
        return analyse_many(args)
    args.input = args.input[0]
    return cmd_analyse(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rattle", description="Gear rattle analysis commands (no ROS needed).")
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("map", help="theoretical contour maps of disconnection amplitude (Figs. 10, 16)",
                       description="Closed-form (Section 5) and/or full-simulation (Eq. 43) maps of disconnection "
                       "amplitude over forcing amplitude and phase relative to the eccentricity sinusoid, for one "
                       "rig file and alignment. Writes NPZ, CSV and PNG per map into --out.")
    m.add_argument("--rig", required=True, help="rig file (YAML), e.g. rigs/seed_rig.yaml")
    m.add_argument("--alignment", default="C", help="A (Psi=0), B (pi/2), C (pi), 'rig', or Psi in rad (default C)")
    m.add_argument("--eps", default="0.39:0.46:64", help="START:STOP:N forcing amplitudes, rad (default 0.39:0.46:64)")
    m.add_argument("--phase", default="0:6.2832:64", help="START:STOP:N phases relative to the sinusoid, rad")
    m.add_argument("--method", default="both", choices=["closed_form", "simulation", "both"])
    m.add_argument("--interface", default="ste", choices=["ste", "paper"],
                   help="interface forcing from the Eq. 7 sinusoid (ste) or the seed's Eqs. 38-41 with runout (paper)")
    m.add_argument("--sv", default=None, help="Eq. 67 perturbation S_RAD,V_RAD_PER_S for the closed form, e.g. 1e-3,-0.06")
    m.add_argument("--periods", type=int, default=60, help="forcing periods per simulated point (default 60)")
    m.add_argument("--rotation-hz", type=float, default=1.0, help="gross rotation rate Omega, Hz (default 1)")
    m.add_argument("--out", required=True, help="output directory")
    m.add_argument("--stack", default=None, help="NAME=START:STOP:N: one map per value of damping, inertia, backlash "
                   "or alignment, and one NPZ of the stack")
    m.add_argument("--scheduler", default=None, help="compute the map in tiles on this Dask scheduler (tcp://host:port)")
    m.add_argument("--workers", type=int, default=None, help="compute the map in tiles on N local worker processes")
    m.add_argument("--tile", type=int, default=32, help="tile edge in grid points on a cluster (default 32)")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=cmd_map)
    a = sub.add_parser("analyse", aliases=["analyze"], help="what the model gets wrong, from a bag or a run-set",
                       description="Identify, predict, compare, name the cause, extend the model and measure the gain "
                       "on held-out runs. INPUT is a gear-rattle-runset/1 directory (runset.json + CSV files) or a bag "
                       "recorded by the suite, with at least 4 runs. Writes report.json, report.md, figures and data "
                       "into --out.")
    a.add_argument("input", nargs="+", help="run-set directory (or its runset.json) or rosbag2 directory / .mcap "
                   "file; several (or globs): one report each under OUT/<name>/ and OUT/index.csv, index.md")
    a.add_argument("--out", required=True, help="output directory")
    a.add_argument("--scheduler", default=None, help="analyse the inputs on this Dask scheduler (tcp://host:port)")
    a.add_argument("--workers", type=int, default=None, help="analyse the inputs on N local worker processes")
    a.add_argument("--rig", default=None, help="rig file the bag was recorded with (bags only; default: the seed rig)")
    a.add_argument("--model-periods", type=int, default=30, help="steady periods simulated per run and model (30)")
    a.add_argument("--quiet", action="store_true", help="no progress bars")
    a.set_defaults(func=cmd_analyse_inputs)
    from .campaign.command import add_parser as add_campaign_parser

    add_campaign_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("rattle: interrupted; no report written", file=sys.stderr)
        return 130
    except BadInputError as exc:
        print(f"rattle {args.command}: error: {exc.one_line()}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

