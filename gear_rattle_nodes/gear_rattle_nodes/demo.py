"""``./rattle demo``: the main job end to end on the simulated rig.

1. launch the suite (``config/sim_rig.yaml``: simulated rig in lockstep, servo process,
   forcing generator, analyser, predictor, recorder) with its logs in ``OUT/launch.log``;
2. run a small sweep (default 3 amplitudes x 4 phases, durations shortened) through the RunSweep
   action, showing progress and the live measured / predicted amplitudes;
3. stop the graph cleanly (motor first, bag closed);
4. post-process the bag offline (``analyser.offline_measurements``: the same ``dte`` code as the
   live node) into per-run mean disconnection amplitudes, check them against the live ones, and
   draw the contour map over forcing amplitude and phase relative to the eccentricity sinusoid
   (``gear_rattle_analysis.maps``);
5. print where the bag and the map are.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from gear_rattle_analysis import topics as suite_topics

__all__ = ["analyse_bag", "client_sees_observers", "draw_map", "main"]

CONFIG = Path(__file__).resolve().parents[1] / "config" / "sim_rig.yaml"
TWO_PI = 2.0 * math.pi


def analyse_bag(bag: Path | str, backlash_rad: float, baseline_skip_s: float = 1.0, transient_periods: int = 3):
    """Offline results of a recorded sweep.

    Returns a dict with ``plan`` (ForcingPlan), ``offline`` (run id -> (fit, periods)),
    ``live`` (run id -> list of (period_index, amplitude, phase_rel)), ``predicted``
    (run id -> Prediction fields) and ``rows`` (one summary dict per run).
    """
    from gear_rattle_analysis import dte
    from gear_rattle_analysis.bag.reader import BagReader
    from gear_rattle_analysis.plan import ForcingPlan

    from .analyser import offline_measurements

    reader = BagReader(bag)
    topics = {t.name if hasattr(t, "name") else t for t in _topic_names(reader)}
    plans = reader.topic_arrays(suite_topics.FORCING_PLAN.name)["data"]
    if len(plans) == 0:
        raise RuntimeError(f"{bag}: no /forcing/plan message: cannot tell the runs apart")
    plan = ForcingPlan.from_json(plans[-1])  # the last one (a cancel shortens the plan)
    enc = reader.encoder_samples()  # per-sample /encoder/sample or batched /encoder/samples, or both
    stamp = enc["stamp_ns"]
    order = np.argsort(stamp, kind="stable")
    offline = offline_measurements(plan, stamp[order], enc["drive_angle_rad"][order], enc["driven_angle_rad"][order],
                                   backlash_rad, baseline_skip_s)
    live: dict[str, list] = {}
    if suite_topics.ANALYSIS_MEASUREMENT.name in topics:
        m = reader.topic_arrays(suite_topics.ANALYSIS_MEASUREMENT.name)
        for rid, k, amp, ph in zip(m["run_id"], m["period_index"], m["amplitude_rad"], m["phase_rel_rad"]):
            live.setdefault(str(rid), []).append((int(k), float(amp), float(ph)))
    predicted: dict[str, dict] = {}
    if suite_topics.ANALYSIS_PREDICTION.name in topics:
        p = reader.topic_arrays(suite_topics.ANALYSIS_PREDICTION.name)
        for i, rid in enumerate(p["run_id"]):
            predicted[str(rid)] = {k: p[k][i] for k in ("predicted_amplitude_rad", "interface_forcing_h",
                                                         "interface_forcing_h_crit", "phase_rel_rad")}
    rows = []
    for k in range(plan.active_runs):
        run = plan.runs[k]
        if run.run_id not in offline:
            continue
        fit, periods = offline[run.run_id]
        mean, se, n = dte.steady_state_mean(periods, transient_periods)
        live_amps = [a for (i, a, _) in live.get(run.run_id, []) if i >= transient_periods]
        pr = predicted.get(run.run_id, {})
        rows.append({
            "run_id": run.run_id, "eps_rad": run.eps_rad, "phase_rad": run.phase_rad,
            "phase_rel_rad": float(dte.relative_phase(run.phase_rad, fit) % TWO_PI),
            "ecc_amplitude_rad": fit.amplitude_rad, "n_periods": n, "mean_amplitude_rad": mean,
            "standard_error_rad": se, "live_mean_amplitude_rad": float(np.mean(live_amps)) if live_amps else math.nan,
            "predicted_amplitude_rad": float(pr.get("predicted_amplitude_rad", math.nan)),
            "h_over_h_crit": float(pr["interface_forcing_h"] / pr["interface_forcing_h_crit"]) if pr else math.nan,
        })
    return {"plan": plan, "offline": offline, "live": live, "predicted": predicted, "rows": rows}


def client_sees_observers(node, n: int = 2) -> bool:
    """The encoder stream the servo process publishes (per sample or batched) has ``n`` subscribers
    (recorder and analyser); the analyser also subscribes to the other form, which is not enough."""
    for topic in (suite_topics.ENCODER_SAMPLES.name, suite_topics.ENCODER_SAMPLE.name):
        if node.count_publishers(topic) > 0:
            return node.count_subscribers(topic) >= n
    return False


def _topic_names(reader) -> list[str]:
    for attr in ("topics", "topic_names"):
        v = getattr(reader, attr, None)
        if v is None:
            continue
        v = v() if callable(v) else v
        return list(v.keys()) if isinstance(v, dict) else list(v)
    return [suite_topics.ANALYSIS_MEASUREMENT.name, suite_topics.ANALYSIS_PREDICTION.name]


def draw_map(rows: list[dict], out_dir: Path, backlash_rad: float, title: str) -> Path:
    """Contour map of the per-run mean amplitudes (the paper's Fig. 11 from measured data)."""
    eps = np.array([r["eps_rad"] for r in rows])
    ph = np.array([r["phase_rel_rad"] for r in rows])
    amp = np.array([r["mean_amplitude_rad"] for r in rows])
    hr = np.array([r["h_over_h_crit"] for r in rows])
    try:
        from gear_rattle_analysis import maps

        levels, grid, values = maps.scattered_map_grid(eps, ph, amp)
        _, _, hgrid = maps.scattered_map_grid(eps, ph, hr) if np.isfinite(hr).any() else (None, None, np.full_like(values, np.nan))
        m = maps.AmplitudeMap(levels, grid, np.nan_to_num(values), hgrid, "measured (offline, from the bag)", title,
                              backlash_rad)
        paths = maps.write_map(m, out_dir, "map")
        png = next(p for p in paths if p.suffix == ".png")
    except ImportError:  # no maps module: a plain matplotlib contour of the per-run means
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 5))
        cs = ax.tricontourf(ph, eps, amp * 1e3, levels=20)
        fig.colorbar(cs, ax=ax, label="disconnection amplitude (mrad)")
        ax.set_xlabel("forcing phase relative to eccentricity sinusoid (rad)")
        ax.set_ylabel("forcing amplitude eps (rad)")
        ax.set_title(title, fontsize=9)
        png = out_dir / "map.png"
        fig.savefig(png, dpi=110)
        plt.close(fig)
    return png


def parse_args(argv):
    p = argparse.ArgumentParser(prog="rattle demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None, help="output folder (default out/demo-<UTC time>)")
    p.add_argument("--config", type=Path, default=CONFIG, help="launch config (default: the simulated rig)")
    p.add_argument("--eps", type=float, nargs="+", default=[0.40, 0.43, 0.46])
    p.add_argument("--phases", type=float, nargs="+", default=[0.0, 1.5708, 3.1416, 4.7124])
    p.add_argument("--baseline-s", type=float, default=3.0)
    p.add_argument("--ramp-s", type=float, default=1.0)
    p.add_argument("--forcing-s", type=float, default=9.0)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="launch config variable")
    p.add_argument("--domain-id", type=int, default=None, help="ROS domain id (default: $ROS_DOMAIN_ID or 57)")
    p.add_argument("--timeout-s", type=float, default=1800.0)
    p.add_argument("--view", action="store_true",
                   help="also serve the sweep live to Foxglove (the config's view: section, default ws://127.0.0.1:8765)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id if args.domain_id is not None else os.environ.get("ROS_DOMAIN_ID", "57"))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    root = Path(os.environ.get("RATTLE_ROOT", Path.cwd()))
    out = (args.out or root / "out" / ("demo-" + datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ"))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    from .launcher import Launcher, LaunchError, load_config, parse_overrides

    overrides = {"bag": str(bag), "baseline_s": str(args.baseline_s), "ramp_s": str(args.ramp_s),
                 "forcing_s": str(args.forcing_s)}
    try:
        overrides.update(parse_overrides(args.set))
        config = load_config(args.config, overrides, view=args.view)
    except LaunchError as exc:
        print(f"rattle demo: {exc}", file=sys.stderr)
        return 2
    rig_file = config.variables.get("rig_file", "")
    log_path = out / "launch.log"
    log = log_path.open("w", encoding="utf-8")
    launcher = Launcher(config, out=log)
    stop = threading.Event()
    result_box: dict = {}
    thread = threading.Thread(target=lambda: result_box.__setitem__("rc", launcher.run(stop)), daemon=True)
    t_start = time.monotonic()
    n_runs = len(args.eps) * len(args.phases)
    print(f"[demo] launching the suite on the simulated rig ({config.variables.get('clock_mode')}); logs: {log_path}")
    print(f"[demo] sweep: {len(args.eps)} amplitudes x {len(args.phases)} phases = {n_runs} runs, baseline "
          f"{args.baseline_s:g} s, ramp {args.ramp_s:g} s, forcing {args.forcing_s:g} s (sim time)")
    view = next((p for p in config.processes if p.name == "view"), None)
    if view is not None:
        host, port = view.args[view.args.index("--host") + 1], view.args[view.args.index("--port") + 1]
        print(f"[demo] Foxglove view: open ws://{host}:{port} (layout gear_rattle_nodes/config/foxglove_layout.json)")
    thread.start()
    import rclpy

    from .sweep import SweepClient, progress_printer

    rclpy.init()
    client = SweepClient("rattle_demo")
    rc = 0
    try:
        if not client.wait_for_server(90.0):
            print(f"[demo] the forcing generator did not come up; see {log_path}", file=sys.stderr)
            return 1
        # the recorder subscribes when it discovers the topics: wait for it on the 1 kHz stream
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not client_sees_observers(client.node):
            client.spin_for(0.2)
        client.spin_for(1.0)
        print(f"[demo] graph up after {time.monotonic() - t_start:.1f} s; sweep starts")
        t_sweep = time.monotonic()
        accepted, result = client.run(args.eps, args.phases, 1.0, args.baseline_s, args.ramp_s, args.forcing_s,
                                      "", args.timeout_s, progress_printer())
        wall = time.monotonic() - t_sweep
        if not accepted or result is None or not result.success:
            print(f"[demo] sweep failed: {getattr(result, 'message', 'no result')}", file=sys.stderr)
            rc = 1
        else:
            print(f"[demo] sweep done in {wall:.1f} s wall: {result.message}")
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and len(client.predictions) < n_runs:
            client.spin_for(0.2)
        client.spin_for(1.0)
    finally:
        client.close()
        rclpy.try_shutdown()
        stop.set()
        thread.join(timeout=60.0)
        log.close()
    launch_rc = result_box.get("rc", -1)
    print(f"[demo] graph stopped (launcher exit {launch_rc})")
    if launch_rc != 0:
        rc = rc or 1
    # ---------------------------------------------------------------- post-processing
    from gear_rattle_analysis.params import GearRig, load_rig

    rig = load_rig(rig_file).rig if rig_file and Path(rig_file).exists() else GearRig()
    res = analyse_bag(bag, rig.backlash_rad)
    rows = res["rows"]
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()) if rows else ["run_id"])
        w.writeheader()
        w.writerows(rows)
    print("[demo] per run (steady-state mean over the forcing periods after 3 transient periods):")
    print(f"[demo]   {'run':<16} {'eps':>5} {'phi_rel':>7} {'offline':>11} {'live':>11} {'predicted':>11}  n")
    worst = 0.0
    for r in rows:
        worst = max(worst, abs(r["mean_amplitude_rad"] - r["live_mean_amplitude_rad"])
                    if math.isfinite(r["live_mean_amplitude_rad"]) else 0.0)
        print(f"[demo]   {r['run_id']:<16} {r['eps_rad']:5.3f} {r['phase_rel_rad']:7.3f} {r['mean_amplitude_rad']:11.4e} "
              f"{r['live_mean_amplitude_rad']:11.4e} {r['predicted_amplitude_rad']:11.4e}  {r['n_periods']}")
    print(f"[demo] live vs offline per-run means: largest difference {worst:.2e} rad")
    png = draw_map(rows, out, rig.backlash_rad,
                   f"measured disconnection amplitude, simulated rig, {len(rows)} runs (bag {bag.name})")
    (out / "summary.json").write_text(json.dumps({"bag": str(bag), "map": str(png), "runs": rows}, indent=1,
                                                 default=float))
    print(f"[demo] bag: {bag}")
    print(f"[demo] map: {png}")
    print(f"[demo] total {time.monotonic() - t_start:.1f} s wall")
    return rc


if __name__ == "__main__":
    sys.exit(main())
