"""Command dispatcher of the node suite: ``python -m gear_rattle_nodes.cli SUBCOMMAND [ARGS...]``.

``./rattle SUBCOMMAND`` ends here for every subcommand that is not one of ./rattle's own
(setup, test, exec, env) or the analysis ones (map, analyse).

To add a subcommand, add one line to :data:`COMMANDS` (name -> ``"module:function"``) and one
to :data:`HELP`.  The module is imported only when its subcommand runs, so a subcommand that
needs rclpy costs nothing to the others.  The function is called with the remaining arguments
(``list[str]``) and returns the process exit code (``int``; ``None`` counts as 0).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


#: subcommand -> "module:function".  Register only commands whose module exists.
COMMANDS: dict[str, str] = {
    "demo": "gear_rattle_nodes.demo:main",
    "launch": "gear_rattle_nodes.launcher:main",
    "sweep": "gear_rattle_nodes.sweep:main",
    "record": "gear_rattle_nodes.recorder:main",
    "play": "gear_rattle_nodes.player:main",
    "bag": "gear_rattle_analysis.bag:main",
    "sim-rig": "gear_rattle_nodes.hardware.sim_controller:main",
    "foundation-demo": "gear_rattle_nodes.cli:foundation_demo",
}

#: subcommand -> one line of help.
HELP: dict[str, str] = {
    "demo": "the main job: launch the suite on the simulated rig (lockstep), run a small sweep, record it, draw the map (--view: live in Foxglove)",
    "launch": "launch CONFIG.yaml: start the node processes (simulated rig by default), Ctrl-C stops the motor first; --view adds the Foxglove view",
    "sweep": "run an amplitude x phase sweep on a running graph (action client) and record it",
    "record": "record suite topics to a rosbag2 MCAP bag (-o BAG, --topics, --all)",
    "play": "play BAG into the graph with /clock (--rate, --topics, --start-offset-s, --loop); --view: serve it to Foxglove",
    "bag": "bag info BAG | bag recover BAG: summarise a bag, rebuild one after a crash",
    "sim-rig": "run the simulated rig's I/O controller process (UDP, lockstep or real time)",
    "foundation-demo": "publish/receive one message of every gear_rattle_msgs type and write them to an MCAP bag",
}
# (map and analyse are the analysis commands: ./rattle dispatches them to gear_rattle_analysis.cli)


def _resolve(target: str):
    module_name, _, func_name = target.partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, func_name)


def list_commands() -> str:
    width = max(len(name) for name in COMMANDS)
    return "\n".join(f"{name:<{width}}  {HELP.get(name, '')}" for name in sorted(COMMANDS))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="gear_rattle_nodes.cli",
        description="Node suite of the gear rattle rig. Subcommands:\n" + list_commands(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--list-commands", action="store_true", help="print the subcommands and exit")
    parser.add_argument("command", nargs="?", help="subcommand to run")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments of the subcommand")
    ns = parser.parse_args(argv[:1] if argv and not argv[0].startswith("-") else argv)
    if ns.list_commands:
        print(list_commands())
        return 0
    if not ns.command:
        parser.print_help()
        return 2
    if ns.command not in COMMANDS:
        print(f"unknown subcommand {ns.command!r}; known: {', '.join(sorted(COMMANDS))}", file=sys.stderr)
        return 2
    func = _resolve(COMMANDS[ns.command])
    rc = func(argv[1:])
    return 0 if rc is None else int(rc)


# --------------------------------------------------------------------------- foundation demo
# A minimal, honest end-to-end path through what exists at the foundation stage: every message
# type of gear_rattle_msgs goes through a real rclpy publisher and subscription (Fast DDS,
# localhost discovery), the received CDR bytes are written to an MCAP rosbag2 bag with rosbags,
# and the bag is read back and checked.  The real demo (gear_rattle_nodes.demo) replaces it.


def foundation_demo(argv: list[str]) -> int:
    import datetime
    import os
    import time
    from pathlib import Path

    parser = argparse.ArgumentParser(prog="rattle demo", description=HELP["demo"])
    parser.add_argument("--out", type=Path, default=None, help="output folder (default out/demo-<UTC time>)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the messages")
    args = parser.parse_args(argv)

    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    import gear_rattle_msgs.action as act
    import gear_rattle_msgs.msg as m

    root = Path(os.environ.get("RATTLE_ROOT", Path.cwd()))
    out = args.out or root / "out" / ("demo-" + datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ"))
    out.mkdir(parents=True, exist_ok=True)
    bag_path = out / "bag"

    stamp_ns = time.time_ns()
    samples = [
        m.EncoderSample(hardware_stamp_ns=stamp_ns, sequence=1, counts_drive=40000, counts_driven=39990,
                        counts_per_rev=40000, drive_angle_rad=6.283185307179586, driven_angle_rad=6.281614510852767),
        m.ForcingSetpoint(drive_angle_rad=1.0, drive_velocity_rad_per_s=6.283185307179586, eps_rad=0.43,
                          phase_rad=4.3072, rotation_hz=1.0, segment=m.ForcingSetpoint.SEGMENT_FORCING,
                          run_id="demo-0", segment_time_s=1.5),
        m.ServoCommand(torque_nm=1.2, unsaturated_torque_nm=1.2, tracking_error_rad=1e-4, saturated=False,
                       state=m.ServoCommand.STATE_RUNNING, encoder_sequence=1),
        m.DisconnectionMeasurement(run_id="demo-0", period_index=3, amplitude_rad=0.004, phase_rel_rad=0.3654,
                                   eps_rad=0.43, far_flank_hit=False),
        m.Prediction(model_name="none-yet", run_id="demo-0", eps_rad=0.43, phase_rel_rad=0.3654),
        m.EccentricityFit(run_id="demo-0", amplitude_rad=1.9e-3, phase_rad=0.7, n_samples=20000, rotation_hz=1.0),
        m.RigStatus(level=m.RigStatus.LEVEL_OK, node="foundation_demo", faults=[], detail="foundation demo"),
        act.RunSweep.Goal(eps_values_rad=[0.39, 0.43, 0.46], phase_values_rad=[0.0, 0.7854], rotation_hz=1.0,
                          baseline_s=20.0, ramp_s=5.0, forcing_s=60.0, run_prefix="demo"),
        act.RunSweep.Feedback(run_index=1, runs_total=6, eps_rad=0.39, phase_rad=0.7854, segment="forcing",
                              fraction_done=0.25),
        act.RunSweep.Result(success=True, message="demo", runs_completed=6),
    ]

    def type_name(msg) -> str:
        mod = type(msg).__module__.split(".")  # gear_rattle_msgs.msg._encoder_sample
        return f"{mod[0]}/{mod[1]}/{type(msg).__name__}"

    rclpy.init()
    node = rclpy.create_node("rattle_foundation_demo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    received: dict[str, bytes] = {}
    pubs = []
    for msg in samples:
        topic = "/demo/" + type_name(msg).replace("/", "_")
        pubs.append((node.create_publisher(type(msg), topic, qos), msg, topic))
        node.create_subscription(type(msg), topic, lambda data, t=topic: received.setdefault(t, data), qos, raw=True)
    for msg in samples:
        if hasattr(msg, "header"):
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.header.frame_id = "demo"
    t0 = time.monotonic()
    try:
        while len(received) < len(samples) and time.monotonic() - t0 < args.timeout:
            for pub, msg, topic in pubs:
                if topic not in received:
                    pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    missing = [t for _, _, t in pubs if t not in received]
    if missing:
        print(f"demo: no message received on {missing} within {args.timeout} s", file=sys.stderr)
        return 1

    typestore = _typestore_for_package()
    with Writer(bag_path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for i, (_, msg, topic) in enumerate(pubs):
            conn = writer.add_connection(topic, type_name(msg), typestore=typestore)
            writer.write(conn, stamp_ns + i, received[topic])
    n_read = 0
    with Reader(bag_path) as reader:
        for conn, _, raw in reader.messages():
            typestore.deserialize_cdr(raw, conn.msgtype)
            msg = next(msg for _, msg, topic in pubs if topic == conn.topic)
            if deserialize_message(raw, type(msg)) != msg:
                print(f"demo: message on {conn.topic} changed on the way", file=sys.stderr)
                return 1
            n_read += 1
    print(f"demo: {len(samples)} message types published and received over rclpy (domain {args.domain_id}, "
          f"localhost discovery); {n_read} messages written to and read back from the MCAP bag:")
    print(bag_path)
    return 0


def _typestore_for_package():
    """rosbags typestore (Kilted) with the gear_rattle_msgs topic types registered from the installed
    .msg/.action files (share/gear_rattle_msgs, found through AMENT_PREFIX_PATH).  Service requests /
    responses are left out: they travel on no topic, and rosbags' type system cannot name pkg/srv/..."""
    import os
    import re
    from pathlib import Path

    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    share = None
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        cand = Path(prefix) / "share" / "gear_rattle_msgs"
        if (cand / "msg").is_dir():
            share = cand
            break
    if share is None:
        raise RuntimeError("gear_rattle_msgs share folder not found on AMENT_PREFIX_PATH (run through ./rattle)")
    typestore = get_typestore(Stores.ROS2_KILTED)
    types = {}

    def add(text: str, name: str) -> None:
        (fields,) = get_types_from_msg(text, name).values()
        types[name] = fields

    for path in sorted((share / "msg").glob("*.msg")):
        add(path.read_text(), f"gear_rattle_msgs/msg/{path.stem}")
    for path in sorted((share / "action").glob("*.action")):
        goal, result, feedback = re.split(r"^---\s*$", path.read_text(), flags=re.MULTILINE)
        add(goal, f"gear_rattle_msgs/action/{path.stem}_Goal")
        add(result, f"gear_rattle_msgs/action/{path.stem}_Result")
        add(feedback, f"gear_rattle_msgs/action/{path.stem}_Feedback")
    typestore.register(types)
    return typestore


if __name__ == "__main__":
    sys.exit(main())
