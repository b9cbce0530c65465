"""encoder_bridge node: the hardware boundary (ros2_control style) of the rig suite.

The bridge owns a :class:`~gear_rattle_nodes.hardware.interface.RigDriver` (``make_driver``:
``"udp"``, the GRIO protocol of docs/protocol.md, spoken by the real rig's I/O controller and by
``sim_controller``).  The driver does the datagram work (checksum, sequence gaps, duplicates,
int32 counter wrap, unwrapping counts to angles); the bridge adds ROS: it stamps each reading
with ROS time, publishes it as ``gear_rattle_msgs/EncoderSample`` on ``/encoder/sample`` (or, with
``batch_size`` > 1, ``batch_size`` samples at a time as ``EncoderSampleBatch`` on ``/encoder/samples``:
docs/nodes.md, "Batched streams") and its health as ``RigStatus``, and forwards torque commands
to the driver.

The bridge does not spin a loop of its own: :mod:`gear_rattle_nodes.servo_process` runs the
read - update - write loop, calling :meth:`EncoderBridge.read` and :meth:`EncoderBridge.write`
on one thread with the ``pd_servo`` node's update in between (no ROS message on the 1 kHz path).

Time stamps (parameter ``stamp_source``):

``hardware``  ROS time = the controller's hardware stamp (+ ``hardware_offset_ns``).  Right in
              lockstep, where ``sim_controller --publish-clock`` publishes exactly this on /clock.
``synced``    ROS time = hardware stamp + an offset estimated as the minimum of
              (receipt time - hardware stamp) over a sliding window: receipt jitter does not enter
              the stamps (real time, real rig).
``receipt``   ROS time when the datagram was read.
"""

from __future__ import annotations

from array import array
from collections import deque

from rclpy.node import Node

from gear_rattle_analysis import topics as suite_topics

from .hardware.interface import DriverConfigError, EncoderReading, make_driver
from .protocol import StatusBits, StatusDatagram, StatusEvent
from .qos import STATUS_DEPTH, batch_stream_depth, stream_qos

__all__ = ["EncoderBridge", "SAMPLE_TOPIC", "SAMPLE_BATCH_TOPIC"]

SAMPLE_TOPIC = suite_topics.ENCODER_SAMPLE.name  # EncoderSample, one per control period (batch_size 0 or 1)
SAMPLE_BATCH_TOPIC = suite_topics.ENCODER_SAMPLES.name  # EncoderSampleBatch, batch_size samples per message


class EncoderBridge(Node):
    """ROS node ``encoder_bridge``: driver, EncoderSample on ``/encoder/sample``, RigStatus on ``/encoder/status``."""

    PARAMS = {
        "driver": "udp",
        "controller_host": "127.0.0.1",
        "controller_port": 17400,
        "local_host": "127.0.0.1",
        "local_port": 17401,
        "counts_per_rev": 40000,
        # the GRIO key shared with the controller (an owner-only file, docs/protocol.md); "" takes GRIO_KEY_FILE
        "key_file": "",
        # bind local_host even when it is 0.0.0.0 (every interface); refused otherwise
        "allow_any_interface": False,
        "stamp_source": "hardware",
        "hardware_offset_ns": 0,
        "sync_window": 2000,
        "frame_id": "sim",
        "reliable_streams": True,
        "stream_depth": 5000,
        "status_period_s": 1.0,
        # > 1: publish EncoderSampleBatch on /encoder/samples, one per batch_size samples, instead of
        # one EncoderSample per sample on /encoder/sample (0 or 1; the default, the real-time rig's)
        "batch_size": 1,
    }

    def __init__(self, **kwargs) -> None:
        from gear_rattle_msgs.msg import EncoderSample, EncoderSampleBatch, RigStatus

        super().__init__("encoder_bridge", **kwargs)
        for name, default in self.PARAMS.items():
            self.declare_parameter(name, default)
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        self.stamp_source = str(g("stamp_source"))
        if self.stamp_source not in ("hardware", "synced", "receipt"):
            raise SystemExit(f"encoder_bridge: stamp_source must be hardware, synced or receipt, not {self.stamp_source!r}")
        self.hardware_offset_ns = int(g("hardware_offset_ns"))
        self.frame_id = str(g("frame_id"))
        self.counts_per_rev = int(g("counts_per_rev"))
        try:
            self.driver = make_driver(
                str(g("driver")),
                controller_host=str(g("controller_host")),
                controller_port=int(g("controller_port")),
                local_host=str(g("local_host")),
                local_port=int(g("local_port")),
                counts_per_rev=self.counts_per_rev,
                key_file=str(g("key_file")),
                allow_any_interface=bool(g("allow_any_interface")),
            )
        except DriverConfigError as exc:  # a bad key file, a bind to every interface, a bad port: one line
            raise SystemExit(f"encoder_bridge: {exc}") from None
        self._EncoderSample = EncoderSample
        self._RigStatus = RigStatus
        self._msg = EncoderSample()
        self._msg.header.frame_id = self.frame_id
        self._msg.counts_per_rev = self.counts_per_rev
        self.batch_size = max(int(g("batch_size")), 1)
        self._EncoderSampleBatch = EncoderSampleBatch
        self.stream_messages = 0  # messages published on the sample stream (flow control counts these)
        if self.batch_size > 1:
            qos = stream_qos(bool(g("reliable_streams")), batch_stream_depth(int(g("stream_depth")), self.batch_size))
            self.sample_pub = self.create_publisher(EncoderSampleBatch, SAMPLE_BATCH_TOPIC, qos)
        else:
            qos = stream_qos(bool(g("reliable_streams")), int(g("stream_depth")))
            self.sample_pub = self.create_publisher(EncoderSample, SAMPLE_TOPIC, qos)
        self._new_batch()
        self.status_pub = self.create_publisher(RigStatus, suite_topics.ENCODER_STATUS.name, STATUS_DEPTH)
        self._sync: deque[int] = deque(maxlen=max(int(g("sync_window")), 1))
        self._sync_min: int | None = None
        self.controller_events: list[str] = []
        self.on_controller_shutdown = None  # callable(reason) set by the servo process
        self.driver.on_status(self._on_status)
        period = float(g("status_period_s"))
        self.status_period_s = period
        # a timer on the executor; the servo process cancels it and publishes from its loop instead
        # (after a torque write: no executor wake-up, no GIL hand-over on the loop's latency path)
        self.status_timer = self.create_timer(period, self.publish_status) if period > 0 else None
        self._faults: list[str] = []

    # ------------------------------------------------------------------ driver
    def open(self) -> None:
        self.driver.open()
        host, port = self.driver.local_address
        self.get_logger().info(
            f"driver {self.driver.driver_name} open: local {host}:{port} -> controller "
            f"{self.driver.controller_address[0]}:{self.driver.controller_address[1]}, stamps: {self.stamp_source}"
        )

    def close(self) -> None:
        """Disable the motor (the driver sends zero torque, enable off) and close."""
        self.driver.close()

    def read(self, timeout_s: float) -> EncoderReading | None:
        return self.driver.read(timeout_s)

    def write(self, torque_nm: float, enable: bool, answers_sequence: int) -> bool:
        return self.driver.write(torque_nm, enable, answers_sequence)

    def _on_status(self, status: StatusDatagram) -> None:
        if status.event == StatusEvent.SHUTDOWN or status.status & StatusBits.SHUTTING_DOWN:
            reason = "rig controller shutting down (STATUS SHUTDOWN)"
            self._faults = [reason]
            if self.on_controller_shutdown is not None:
                self.on_controller_shutdown(reason)
        elif status.event == StatusEvent.WATCHDOG:
            self._faults = ["rig controller watchdog tripped (no torque command in time)"]
        elif status.event == StatusEvent.FAULT:
            self._faults = ["rig controller fault"]

    # ------------------------------------------------------------------ time
    def stamp_ns(self, reading: EncoderReading) -> int:
        """ROS time [ns] of a reading (see ``stamp_source``)."""
        if self.stamp_source == "hardware":
            return reading.hardware_stamp_ns + self.hardware_offset_ns
        now = self.get_clock().now().nanoseconds
        if self.stamp_source == "receipt":
            return now
        # synced: sliding-window minimum of (receipt - hardware); receipt delays only add
        d = now - reading.hardware_stamp_ns
        if len(self._sync) == self._sync.maxlen and self._sync[0] == self._sync_min:
            self._sync.append(d)
            self._sync_min = min(self._sync)
        else:
            self._sync.append(d)
            self._sync_min = d if self._sync_min is None else min(self._sync_min, d)
        return reading.hardware_stamp_ns + self._sync_min

    # ------------------------------------------------------------------ publishing (observers only)
    def _new_batch(self) -> None:
        self._b_stamp, self._b_hw, self._b_seq = array("q"), array("Q"), array("I")
        self._b_cdrive, self._b_cdriven = array("q"), array("q")
        self._b_drive, self._b_driven = array("d"), array("d")

    @property
    def batch_pending(self) -> int:
        """Samples held for the next batch (0 without batching)."""
        return len(self._b_stamp)

    def publish(self, reading: EncoderReading, stamp_ns: int) -> None:
        """Publish one sample (``batch_size`` <= 1) or add it to the batch, sent when full."""
        if self.batch_size > 1:
            self._b_stamp.append(stamp_ns)
            self._b_hw.append(reading.hardware_stamp_ns)
            self._b_seq.append(reading.sequence & 0xFFFFFFFF)
            self._b_cdrive.append(reading.counts_drive)
            self._b_cdriven.append(reading.counts_driven)
            self._b_drive.append(reading.drive_angle_rad)
            self._b_driven.append(reading.driven_angle_rad)
            if len(self._b_stamp) >= self.batch_size:
                self.flush_batch()
            return
        m = self._msg
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        m.hardware_stamp_ns = reading.hardware_stamp_ns
        m.sequence = reading.sequence
        m.counts_drive = reading.counts_drive
        m.counts_driven = reading.counts_driven
        m.drive_angle_rad = reading.drive_angle_rad
        m.driven_angle_rad = reading.driven_angle_rad
        self.sample_pub.publish(m)
        self.stream_messages += 1

    def flush_batch(self) -> bool:
        """Publish the samples held for the batch now (if any); True when a batch went out."""
        if not len(self._b_stamp):
            return False
        b = self._EncoderSampleBatch()
        b.header.frame_id = self.frame_id
        b.header.stamp.sec, b.header.stamp.nanosec = divmod(self._b_stamp[-1], 1_000_000_000)
        b.counts_per_rev = self.counts_per_rev
        b.stamp_ns, b.hardware_stamp_ns, b.sequence = self._b_stamp, self._b_hw, self._b_seq
        b.counts_drive, b.counts_driven = self._b_cdrive, self._b_cdriven
        b.drive_angle_rad, b.driven_angle_rad = self._b_drive, self._b_driven
        self._new_batch()  # before publishing: a failed publish drops this batch, never repeats it
        self.sample_pub.publish(b)
        self.stream_messages += 1
        return True

    def publish_status(self) -> None:
        c = self.driver.counters if self.driver.is_open else {}
        msg = self._RigStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.node = self.get_name()
        faults = list(self._faults)
        warn = []
        if c.get("sequence_gaps", 0):
            warn.append(f"{c['sequence_gaps']} sequence gap(s), {c.get('samples_missing', 0)} sample(s) missing")
        if c.get("datagrams_rejected", 0):
            warn.append(f"{c['datagrams_rejected']} datagram(s) rejected")
        msg.level = msg.LEVEL_FAULT if faults else (msg.LEVEL_WARN if warn else msg.LEVEL_OK)
        msg.faults = faults + warn
        msg.datagrams_accepted = int(c.get("samples_accepted", 0))
        msg.datagrams_rejected = int(c.get("datagrams_rejected", 0))
        msg.sequence_gaps = int(c.get("sequence_gaps", 0))
        if self.driver.is_open:
            host, port = self.driver.controller_address
            msg.detail = f"{self.driver.driver_name} controller {host}:{port}; " + ", ".join(
                f"{k}={v}" for k, v in sorted(c.items()) if v
            )
        self.status_pub.publish(msg)

