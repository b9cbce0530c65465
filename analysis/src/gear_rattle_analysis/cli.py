"""``./rattle map``, ``./rattle analyse`` and ``./rattle campaign``: the analysis commands (no ROS needed).

Errors in user input (rig files, run-sets, bags, options) end in one line naming the file,
the field and the value, and exit status 2; nothing partial is left looking complete.
"""

from __future__ import annotations

import argparse
import sys

from .commands import MIN_RUNS, cmd_analyse, cmd_map
from .errors import BadInputError, OptionError

__all__ = ["OptionError", "MIN_RUNS", "cmd_analyse", "cmd_map", "main"]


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

