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
import sys

__all__ = ["COMMANDS", "HELP", "list_commands", "main"]

#: subcommand -> "module:function".
COMMANDS: dict[str, str] = {
    "demo": "gear_rattle_nodes.demo:main",
    "launch": "gear_rattle_nodes.launcher:main",
    "sweep": "gear_rattle_nodes.sweep:main",
    "record": "gear_rattle_nodes.recorder:main",
    "play": "gear_rattle_nodes.player:main",
    "bag": "gear_rattle_analysis.bag.cli:main",
    "sim-rig": "gear_rattle_nodes.hardware.sim_controller:main",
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


if __name__ == "__main__":
    sys.exit(main())
