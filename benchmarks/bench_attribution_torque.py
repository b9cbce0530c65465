#!/usr/bin/env python3
"""A torque no candidate models, and the drags beside it: the causes a revision names and this tree's,
on the same run-sets, in one run.

Sets (12-20 runs each, the hidden truth kept here, never in the run-set):

* the independent simulator (``simulators.foreign_rig``, its seed rig): a driven-shaft ripple
  ``R sin(n theta2)`` at orders 3-6 (an effect no candidate models: the right answer is
  ``unexplained``), a damping change, Coulomb friction and nothing (from
  ``benchmarks/bench_foreign_runsets.py``'s scenarios);
* the project's simulated rig (seed rig and the other rig): ripples, damping, friction and none
  (:mod:`gear_rattle_analysis.hidden`, the sizes of ``tests/analysis/test_hidden_compound.py``).

Each set is analysed by ``--ref``'s analysis (``git archive`` unpacked into a temporary directory)
and by this tree's, each in a subprocess::

    nice -n 5 ./rattle exec python benchmarks/bench_attribution_torque.py [--ref HEAD] [--quick]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_attribution_compound import _analyse, _summary  # noqa: E402
from bench_foreign_runsets import build_scenario  # noqa: E402

from gear_rattle_analysis.hidden import (  # noqa: E402
    draw_ripple_scenario,
    draw_scenario,
    make_scenario_runset,
    other_rig_config,
    small_sweep,
)
from gear_rattle_analysis.simulators import foreign_rig as fr  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RIGHT = {"driven_torque_ripple": "unexplained", "damping": "damping", "coulomb_friction": "coulomb_friction",
         "none": "none"}


def sets(quick: bool) -> list[tuple[str, str, object]]:
    """(name, hidden effect, maker of the run-set directory under a given path)."""
    out: list[tuple[str, str, object]] = []
    ripples = [(0.012, 4), (0.012, 3), (0.016, 5), (0.010, 6)] if not quick else [(0.012, 4)]
    for k, (r_nm, n) in enumerate(ripples):
        out.append((f"foreign ripple {r_nm * 1e3:.0f} mN m order {n}", "driven_torque_ripple",
                    lambda p, r_nm=r_nm, n=n, k=k: fr.write_ripple_runset(p, r_nm, n, 7 + k)))
    for effect in ("damping", "coulomb_friction", "none"):
        for seed in ((1,) if quick else (1, 2)):
            out.append((f"foreign {effect} s{seed}", effect,
                        lambda p, e=effect, s=seed: Path(build_scenario(e, s, "seed", (6.0, 1.0, 20.0), p)["runset"])))
    for seed, other in ((11, False), (21, True)) + (() if quick else ((12, False), (22, True))):
        cfg = other_rig_config() if other else None
        rig = "other" if other else "seed"
        out.append((f"{rig} ripple s{seed}", "driven_torque_ripple",
                    lambda p, s=seed, o=other, c=cfg: make_scenario_runset(draw_ripple_scenario(s, c), p / "runset",
                                                                           **small_sweep(o))))
        for effect in ("damping", "coulomb_friction", "none"):
            out.append((f"{rig} {effect} s{seed}", effect,
                        lambda p, e=effect, s=seed, o=other, c=cfg: make_scenario_runset(
                            draw_scenario(e, s, c), p / "runset", **small_sweep(o))))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", default="main", help="the git revision compared with this tree (default main)")
    p.add_argument("--quick", action="store_true", help="one set per kind (about a third of the sets)")
    args = p.parse_args(argv)
    right = {"before": 0, "after": 0}
    with tempfile.TemporaryDirectory(prefix="bench_torque_") as tmp:
        tmp = Path(tmp)
        archive = tmp / "ref.tar"
        subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", "-o", str(archive), args.ref, "analysis"],
                       check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(tmp / "ref", filter="data")
        ref_src, here_src = tmp / "ref" / "analysis" / "src", REPO / "analysis" / "src"
        todo = sets(args.quick)
        print(f"{'set':36s} | {'right':16s} | {args.ref + ' (before)':38s} | this tree (after)")
        for name, effect, make in todo:
            where = tmp / name.replace(" ", "_")
            where.mkdir()
            data = make(where / "runset")
            results = {}
            for label, src in (("before", ref_src), ("after", here_src)):
                rep = _analyse(src, data, where / label)
                results[label] = rep
                right[label] += rep["cause"] == RIGHT[effect]
            print(f"{name:36s} | {RIGHT[effect]:16s} | {_summary(results['before']):38s} | "
                  f"{_summary(results['after'])}", flush=True)
        print(f"\nright: {args.ref} {right['before']}/{len(todo)}, this tree {right['after']}/{len(todo)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
