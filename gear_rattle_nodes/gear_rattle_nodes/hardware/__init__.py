"""Hardware boundary of the rig suite (no ROS import).

Modules, each importing only those above it in this list (and ``gear_rattle_nodes.protocol``):

``interface``        :class:`RigDriver`, :class:`EncoderReading`, :func:`make_driver` (ros2_control-like)
``keyfile``          the shared key file (owner-only), :func:`load_key_file`
``grio_session``     the PC's and the controller's session ends: keys, nonces, sequence rules
``encoder_tracker``  unwrapping of int32 counters, sequence gaps / duplicates / reordering
``udp_driver``       :class:`UdpRigDriver`, the GRIO protocol over UDP (``docs/protocol.md``)
``motor_stop``       :func:`stop_motor`, the launcher's last-resort stop straight to the controller
``sim_controller``   the simulated I/O controller process (``python -m ...hardware.sim_controller``);
                     not imported here, it pulls in the physics and optionally rclpy.

Importing the package registers the ``"udp"`` driver kind.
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
from .keyfile import KeyFileError, load_key_file
from .udp_driver import DRIVER_REJECTIONS, UdpRigDriver

register_driver("udp", UdpRigDriver)

__all__ = [
    "DRIVER_REJECTIONS",
    "TRACKER_REJECTIONS",
    "DriverConfigError",
    "DriverError",
    "EncoderReading",
    "EncoderTracker",
    "KeyFileError",
    "RigDriver",
    "UdpRigDriver",
    "driver_kinds",
    "load_key_file",
    "make_driver",
    "register_driver",
]
