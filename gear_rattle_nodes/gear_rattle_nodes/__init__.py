"""gear_rattle_nodes: the rclpy side of the gear rattle rig suite.

Nodes, hardware drivers (real rig UDP protocol, simulated rig), launcher, recorder and player.
Entry point: ``./rattle SUBCOMMAND`` or ``python -m gear_rattle_nodes.cli SUBCOMMAND``; the
numerics live in ``gear_rattle_analysis`` (no ROS), which the nodes call.
"""

__version__ = "0.1.0"
