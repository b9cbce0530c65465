"""Hardware boundary of the rig suite (no ROS import).

``interface``        :class:`RigDriver`, :class:`EncoderReading`, :func:`make_driver` (ros2_control-like)
``encoder_tracker``  unwrapping of int32 counters, sequence gaps / duplicates / reordering
``udp_driver``       :class:`UdpRigDriver`, the GRIO protocol over UDP (``docs/protocol.md``)
``sim_controller``   the simulated I/O controller process (``python -m ...hardware.sim_controller``);
                     not imported here, it pulls in the physics and optionally rclpy.
"""

from .encoder_tracker import TRACKER_REJECTIONS, EncoderTracker
from .interface import (
    DriverConfigError,
    DriverError,
    EncoderReading,
    RigDriver,
    driver_kinds,
    make_driver,
    register_driver,
)
from .udp_driver import DRIVER_REJECTIONS, UdpRigDriver

__all__ = [
    "DRIVER_REJECTIONS",
    "TRACKER_REJECTIONS",
    "DriverConfigError",
    "DriverError",
    "EncoderReading",
    "EncoderTracker",
    "RigDriver",
    "UdpRigDriver",
    "driver_kinds",
    "make_driver",
    "register_driver",
]
