"""Recorder node: the suite's own ``ros2 bag record`` (rosbag2 layout, MCAP storage).

``./rattle record [-o BAG] [--topics T [T ...] | --all]``

- Subscribes with ``raw=True``: the executor hands over the CDR bytes, nothing is
  deserialised. The callback only appends ``(channel, times, sequence, bytes)`` to a bounded
  queue (``--max-queue``); a dedicated writer thread drains it into a
  :class:`~gear_rattle_analysis.bag.writer.BagWriter`. Each callback also takes what else the
  reader already holds (batched take), so rclpy's per-dispatch cost is paid per batch: this
  took 4 topics x 1 kHz from 45 % loss to none (docs/bags.md).
- Topics: by default every topic whose type is from ``gear_rattle_msgs`` (the suite topics);
  ``--topics`` names them (waiting for those not yet advertised), ``--all`` takes every topic
  except ``/rosout``, ``/parameter_events`` and the recorder's own ``/recorder/status``.
  The graph is polled every 0.5 s, so topics that
  appear later are picked up. Types and definitions come from the graph
  (``get_topic_names_and_types``, the publishers' type hash and offered QoS) and from the
  ``.msg`` files of the installed packages (``AMENT_PREFIX_PATH``), dependencies included.
- Time: ``log_time`` is the middleware's receive stamp (system time), or the node's ROS clock
  with ``--use-sim-time`` (then the bag carries ``/clock`` time like rosbag2 does);
  ``publish_time`` is the publisher's source stamp.
- Loss accounting: per topic, messages dropped because the queue was full, sequence gaps in
  the publishers' publication sequence numbers (messages the middleware never delivered),
  and messages lost after a write fault. All are printed at the end and published in a
  ``gear_rattle_msgs/RigStatus`` on ``/recorder/status`` once a second.
- Crash safety: a chunk is written and fsync-ed at least every ``--chunk-interval-s``
  (default 0.5 s), so a SIGKILL or power loss loses at most about that; ``rattle bag recover``
  rebuilds the bag from what is on disk.
- SIGINT / SIGTERM: keep taking messages until the topics have been quiet for 0.2 s (at most
  3 s: what the middleware already holds is not lost), stop subscribing, drain the queue,
  write summary and ``metadata.yaml``. A second signal during this only prints a note.
- Counts are true: ``written`` is what is on disk (chunks written and fsync-ed; with
  ``--no-fsync`` handed to the OS), never the chunk still in memory.
- Disk full or unwritable path: one ``FAULT`` line on stderr and a RigStatus with
  ``LEVEL_FAULT``; the recording stops (the file is cut back to its last complete chunk and
  closed, the open chunk's messages are counted lost) but the recorder keeps taking its
  subscriptions, dropping and counting, until it is stopped, so that no publisher ever waits on
  it. Exit status 1 after a fault, 2 for bad arguments or when the bag could not be created.
"""

from __future__ import annotations

import argparse
import collections
import importlib
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis.bag import BagError, BagWriteError
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["Recorder", "RecorderOptions", "import_message_class", "main", "qos_profile_to_dict"]

EXCLUDED_BY_DEFAULT = ("/rosout", "/parameter_events", suite_topics.RECORDER_STATUS.name)
SUITE_PACKAGE = "gear_rattle_msgs"
STATUS_TOPIC = suite_topics.RECORDER_STATUS.name


class RecorderError(Exception):
    """The recorder cannot start (bad arguments, unknown types)."""


@dataclass
class RecorderOptions:
    """Options of :class:`Recorder` (the command line maps onto these)."""

    output: Path
    topics: tuple[str, ...] = ()
    all_topics: bool = False
    exclude: tuple[str, ...] = EXCLUDED_BY_DEFAULT
    max_queue: int = 200_000
    qos_depth: int = 1000
    chunk_interval_s: float = 0.5
    chunk_size: int = 4 * 2**20
    compression: str = "zstd"
    fsync: bool = True
    use_sim_time: bool = False
    discovery_period_s: float = 0.5
    status: bool = True
    node_name: str = "recorder"


def import_message_class(msgtype: str) -> type:
    """Import the Python class of ``pkg/msg/Type`` (the generated rosidl module).

    Parameters
    ----------
    msgtype : str
        ``pkg/msg/Type``.

    Returns
    -------
    type
        The message class.

    Raises
    ------
    RecorderError
        The package or class is not importable.
    """
    try:
        pkg, kind, name = msgtype.split("/")
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise RecorderError(f"message type {msgtype} is not importable: {exc}") from None


def _duration_dict(d: Any) -> dict[str, int]:
    ns = int(getattr(d, "nanoseconds", 0))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_profile_to_dict(qos: Any) -> dict[str, Any]:
    """Convert an rclpy ``QoSProfile`` to rosbag2's v9 QoS dict.

    Parameters
    ----------
    qos : rclpy.qos.QoSProfile
        Offered QoS of a publisher.

    Returns
    -------
    dict
        history, depth, reliability, durability, deadline, lifespan, liveliness,
        liveliness_lease_duration, avoid_ros_namespace_conventions.
    """

    def name(policy: Any) -> str:
        return str(getattr(policy, "name", policy)).lower()

    return {
        "history": name(qos.history),
        "depth": int(qos.depth),
        "reliability": name(qos.reliability),
        "durability": name(qos.durability),
        "deadline": _duration_dict(qos.deadline),
        "lifespan": _duration_dict(qos.lifespan),
        "liveliness": name(qos.liveliness),
        "liveliness_lease_duration": _duration_dict(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def _type_hash_text(th: Any) -> str:
    version = getattr(th, "version", -1)
    value = getattr(th, "value", b"")
    if version is None or version < 1 or not value or not any(value):
        return ""
    return f"RIHS{version:02d}_{bytes(value).hex()}"


@dataclass
class _TopicState:
    topic: str
    msgtype: str
    channel_id: int
    received: int = 0
    handed: int = 0  # to the bag writer (in the chunk in progress or on disk)
    dropped_queue: int = 0
    dropped_fault: int = 0
    written: int = 0  # on disk: in chunks written and fsync-ed (--no-fsync: handed to the OS)
    gaps: int = 0


class Recorder:
    """Record topics of the live graph into a rosbag2 (MCAP) bag.

    Parameters
    ----------
    options : RecorderOptions
        What to record and how.
    registry : TypeRegistry, optional
        Message definitions (default: from ``AMENT_PREFIX_PATH``).
    context : rclpy.context.Context, optional
        Context of the node (default: the global one).

    Notes
    -----
    The rclpy node is ``self.node``; spin it with any executor. :meth:`open` creates the bag,
    :meth:`close` drains the queue and finishes it.
    """

    def __init__(self, options: RecorderOptions, registry: TypeRegistry | None = None, context: Any = None) -> None:
        from rclpy.clock import Clock, ClockType
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        self.options = options
        self.registry = registry or TypeRegistry()
        overrides = [Parameter("use_sim_time", Parameter.Type.BOOL, True)] if options.use_sim_time else []
        self.node = Node(options.node_name, parameter_overrides=overrides, context=context)
        # Timers of the recorder run on wall time: with --use-sim-time the ROS clock may not move.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.log = self.node.get_logger()
        self.bag: BagWriter | None = None
        self.queue: collections.deque = collections.deque()
        self.topics: dict[str, _TopicState] = {}
        self._by_channel: dict[int, _TopicState] = {}
        self._subs: list[Any] = []
        self._skipped: set[str] = set()
        self._waiting_logged = False
        self._lock = threading.Lock()
        self._stop_writer = threading.Event()
        self._writer_thread: threading.Thread | None = None
        self._last_pub_seq: dict[tuple[int, bytes], int] = {}
        self.fault: str | None = None
        self.started_ns = 0
        self.last_receive = 0.0
        self._status_pub = None
        self._RigStatus = None
        if options.status:
            try:
                from gear_rattle_msgs.msg import RigStatus
            except ImportError:
                self.log.warning("gear_rattle_msgs not importable: no RigStatus on " + STATUS_TOPIC)
            else:
                self._RigStatus = RigStatus
                self._status_pub = self.node.create_publisher(RigStatus, STATUS_TOPIC, 10)
                self.node.create_timer(1.0, self.publish_status, clock=self._steady)

    # -- bag ---------------------------------------------------------------------------------
    def open(self) -> None:
        """Create the bag, start the writer thread and the graph discovery.

        Raises
        ------
        BagError
            The bag cannot be created (exists, unwritable path).
        """
        o = self.options
        bag = BagWriter(
            o.output,
            registry=self.registry,
            compression=o.compression,
            chunk_size=o.chunk_size,
            max_chunk_interval_s=o.chunk_interval_s,
            fsync=o.fsync,
            custom_data={
                "recorder": "gear_rattle_nodes.recorder",
                "started": datetime.now().astimezone().isoformat(timespec="seconds"),
            },
        )
        try:
            bag.open()
        except BagError as exc:
            self._set_fault(str(exc))
            raise
        self.bag = bag
        self.started_ns = time.time_ns()
        self._writer_thread = threading.Thread(target=self._writer_loop, name="bag-writer", daemon=True)
        self._writer_thread.start()
        self.discover()
        self.node.create_timer(o.discovery_period_s, self.discover, clock=self._steady)

    def _selected(self, topic: str, types: list[str]) -> bool:
        o = self.options
        if o.topics:
            return topic in o.topics
        if topic in o.exclude:
            return False
        if o.all_topics:
            return True
        return any(t.startswith(SUITE_PACKAGE + "/") for t in types)

    def discover(self) -> None:
        """Subscribe to selected topics that appeared in the graph since the last call."""
        if self.bag is None or self.fault and self.bag.failed is not None:
            return
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self.topics or topic in self._skipped or not self._selected(topic, types):
                continue
            if len(types) != 1:
                self.log.warning(f"{topic}: advertised with several types {types}; not recorded")
                self._skipped.add(topic)
                continue
            try:
                self._subscribe(topic, types[0])
            except (RecorderError, BagError) as exc:
                if isinstance(exc, BagWriteError):
                    self._set_fault(str(exc))
                    return
                self.log.error(f"{topic}: not recorded: {exc}")
                self._skipped.add(topic)
        missing = [t for t in self.options.topics if t not in self.topics and t not in self._skipped]
        if missing and not self._waiting_logged:
            self.log.info(f"waiting for topics: {', '.join(missing)}")
            self._waiting_logged = True

    def _subscribe(self, topic: str, msgtype: str) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        pubs = self.node.get_publishers_info_by_topic(topic)
        if not pubs:
            # Seen only through a subscriber so far: wait for a publisher (the graph is re-checked
            # every 0.5 s), or a RELIABLE guess would never match a best-effort 1 kHz publisher
            # and the topic would be recorded empty (found by benchmarks/soak.py).
            return
        cls = import_message_class(msgtype)
        offered = [qos_profile_to_dict(p.qos_profile) for p in pubs]
        hashes = {h for p in pubs if (h := _type_hash_text(getattr(p, "topic_type_hash", None)))}
        type_hash = hashes.pop() if len(hashes) == 1 else None
        reliable = bool(pubs) and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        latched = bool(pubs) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.options.qos_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable or not pubs else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        assert self.bag is not None
        with self._lock:
            cid = self.bag.add_topic(topic, msgtype, type_hash=type_hash, qos=offered)
        state = _TopicState(topic, msgtype, cid)
        self.topics[topic] = state
        self._by_channel[cid] = state
        holder: list = []
        sub = self.node.create_subscription(cls, topic, self._make_callback(state, holder), qos, raw=True)
        holder.append(sub)
        self._subs.append(sub)
        self.log.info(f"recording {topic} [{msgtype}]")

    def _make_callback(self, state: _TopicState, holder: list | None = None):
        """Return the subscription callback of ``state``'s topic.

        The executor hands over one message per dispatch, and a dispatch costs rclpy far more
        than the message itself. So the callback also takes whatever else the reader already
        holds (``Subscription.handle.take_message``, as the executor does) before returning:
        under load the cost of the executor is paid per batch instead of per message.
        """
        queue = self.queue
        append = queue.append
        maxlen = self.options.max_queue
        cid = state.channel_id
        clock = self.node.get_clock() if self.options.use_sim_time else None
        holder = holder if holder is not None else []

        def handle(data: bytes, info: dict) -> None:
            state.received += 1
            if len(queue) >= maxlen:
                state.dropped_queue += 1
                return
            log = clock.now().nanoseconds if clock is not None else info["received_timestamp"]
            append(
                (
                    cid,
                    log,
                    info["source_timestamp"],
                    info.get("publication_sequence_number"),
                    info.get("publisher_gid"),
                    data,
                )
            )

        def callback(data: bytes, info: dict) -> None:
            handle(data, info)
            if holder:
                sub = holder[0]
                for _ in range(1000):  # bounded: other topics get their turn
                    try:
                        with sub.handle:
                            taken = sub.handle.take_message(sub.msg_type, True)
                    except Exception:  # noqa: BLE001 - destroyed during shutdown: the executor stops anyway
                        break
                    if taken is None:
                        break
                    handle(taken[0], taken[1])
            self.last_receive = time.monotonic()

        return callback

    def _writer_loop(self) -> None:
        queue = self.queue
        bag = self.bag
        assert bag is not None
        while True:
            if queue:
                with self._lock:
                    self._drain(queue)
            elif self._stop_writer.is_set():
                break
            else:
                time.sleep(0.005)
            if self.fault is None:
                try:
                    with self._lock:
                        bag.poll()
                except BagWriteError as exc:
                    self._write_fault(exc)
            self._sync_written()

    def _drain(self, queue: collections.deque) -> None:
        """Write what the queue holds (after a fault: drop and count it, the subscriptions keep
        being taken so that no publisher ever waits on the recorder)."""
        popleft = queue.popleft
        bag = self.bag
        assert bag is not None
        last_seq = self._last_pub_seq
        by_channel = self._by_channel
        while queue:
            cid, log, pub, pseq, gid, data = popleft()
            state = by_channel[cid]
            if pseq is not None:
                key = (cid, bytes(gid["data"]) if isinstance(gid, dict) and "data" in gid else b"")
                prev = last_seq.get(key)
                if prev is not None and pseq > prev + 1:
                    state.gaps += pseq - prev - 1
                last_seq[key] = pseq
            if self.fault is not None:
                state.dropped_fault += 1
                continue
            try:
                bag.write(cid, log, data, pub, state.handed)
            except BagWriteError as exc:
                state.dropped_fault += 1
                self._write_fault(exc)
                continue
            state.handed += 1

    def _sync_written(self) -> None:
        """``written`` = what the bag has on disk (chunks written and fsync-ed; ``--no-fsync``:
        handed to the OS), never the chunk still in memory."""
        bag = self.bag
        if bag is None:
            return
        for state in self._by_channel.values():
            rec = bag.topics.get(state.topic)
            if rec is not None:
                state.written = rec.flushed

    def _write_fault(self, exc: BagWriteError) -> None:
        """The disk refused a write: stop the recording, not the graph. The messages handed to the
        bag but not yet on disk are lost (counted), the file is cut back to its last complete
        chunk and closed (a torn bag for ``bag recover``), one FAULT line and a status go out."""
        bag = self.bag
        assert bag is not None
        for state in self._by_channel.values():
            rec = bag.topics.get(state.topic)
            if rec is not None:
                state.dropped_fault += rec.count - rec.flushed
                state.written = rec.flushed
        bag.abort(cut_to_durable=True)
        self._set_fault(f"{exc}; recording stopped, {bag.durable_message_count} messages on disk "
                        f"(run `rattle bag recover {self.options.output}`)")

    def _set_fault(self, text: str) -> None:
        if self.fault is None:
            self.fault = text
            print(f"[recorder] FAULT: {text}", file=sys.stderr, flush=True)
            self.publish_status()

    # -- status ------------------------------------------------------------------------------
    def lost(self) -> dict[str, dict[str, int]]:
        """Per topic: received, written, dropped (queue, fault) and sequence gaps.

        Returns
        -------
        dict
            ``{topic: {'received', 'written', 'dropped_queue', 'dropped_fault', 'gaps'}}``.
        """
        return {
            t: {
                "received": s.received,
                "written": s.written,
                "dropped_queue": s.dropped_queue,
                "dropped_fault": s.dropped_fault,
                "gaps": s.gaps,
            }
            for t, s in self.topics.items()
        }

    def publish_status(self) -> None:
        """Publish a RigStatus: OK, WARN after any loss, FAULT after a write failure.

        ``datagrams_accepted`` = messages on disk, ``datagrams_rejected`` = messages lost, the
        ``queue N`` of ``detail`` = messages taken but not on disk yet: together every message the
        recorder took from its subscriptions (what lockstep flow control counts)."""
        if self._status_pub is None or self._RigStatus is None:
            return
        R = self._RigStatus
        msg = R()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.node = self.options.node_name
        lost = sum(s.dropped_queue + s.dropped_fault for s in self.topics.values())
        gaps = sum(s.gaps for s in self.topics.values())
        faults = []
        if self.fault:
            faults.append(self.fault[:200])
        if lost:
            faults.append(f"{lost} messages dropped")
        if gaps:
            faults.append(f"{gaps} messages missing (sequence gaps)")
        msg.level = R.LEVEL_FAULT if self.fault else (R.LEVEL_WARN if faults else R.LEVEL_OK)
        msg.faults = faults
        queued = len(self.queue)
        buffered = 0 if self.fault else sum(max(0, s.handed - s.written) for s in self.topics.values())
        msg.datagrams_accepted = sum(s.written for s in self.topics.values())
        msg.datagrams_rejected = lost
        msg.sequence_gaps = gaps
        msg.messages_queued = queued + buffered
        # taken = accepted (on disk) + rejected (lost) + queue (waiting: in the writer queue or the open chunk)
        msg.detail = (f"bag {self.options.output}; {len(self.topics)} topics; queue {queued + buffered} "
                      f"({queued} queued, {buffered} in the open chunk)"
                      + ("; recording stopped" if self.fault else ""))
        try:
            self._status_pub.publish(msg)
        except Exception:  # noqa: BLE001 - status is best effort during shutdown
            pass

    # -- shutdown ----------------------------------------------------------------------------
    def settle(self, quiet_s: float = 0.2, max_s: float = 3.0) -> None:
        """Wait (while the executor still spins) until no message arrived for ``quiet_s``.

        Messages already delivered to the middleware's reader history but not yet taken by the
        executor would otherwise be lost when the subscriptions go at shutdown.

        Parameters
        ----------
        quiet_s : float, optional
            Quiet time that ends the wait.
        max_s : float, optional
            Upper bound of the wait (a topic that never goes quiet).
        """
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline and time.monotonic() - self.last_receive < quiet_s:
            time.sleep(0.02)

    def close(self) -> int:
        """Stop subscribing, drain the queue, finish the bag.

        Returns
        -------
        int
            0 when the bag is complete, 1 after a write fault.
        """
        for sub in self._subs:
            self.node.destroy_subscription(sub)
        self._subs.clear()
        self._stop_writer.set()
        if self._writer_thread is not None:
            self._writer_thread.join()
        if self.bag is not None and self.fault is None:
            try:
                self.bag.close()
            except BagWriteError as exc:
                self._write_fault(exc)
        elif self.bag is not None:
            self.bag.abort()
        self._sync_written()
        self.publish_status()
        return 0 if self.fault is None else 1

    def summary_lines(self) -> list[str]:
        """Return the end-of-recording report.

        Returns
        -------
        list of str
            One line for the bag, one per topic.
        """
        state = "FAULT (bag torn: run `rattle bag recover`)" if self.fault else "complete"
        total = sum(s.written for s in self.topics.values())
        lines = [f"[recorder] bag {self.options.output}: {total} messages, {len(self.topics)} topics, {state}"]
        for t, s in sorted(self.topics.items()):
            lines.append(
                f"[recorder]   {t} [{s.msgtype}]: {s.written} written, {s.dropped_queue} dropped (queue full), "
                f"{s.dropped_fault} lost (fault), {s.gaps} missing (sequence gaps)"
            )
        return lines


def _parse(argv: Sequence[str] | None) -> RecorderOptions:
    p = argparse.ArgumentParser(prog="rattle record", description="Record topics into a rosbag2 bag (MCAP storage).")
    p.add_argument("-o", "--output", help="bag directory to create (default: rattle_YYYYmmdd_HHMMSS)")
    sel = p.add_mutually_exclusive_group()
    sel.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="record these topics only")
    sel.add_argument(
        "-a", "--all", action="store_true", help="record all topics (not /rosout, /parameter_events, /recorder/status)"
    )
    p.add_argument("--max-queue", type=int, default=200_000, help="messages buffered for the writer thread")
    p.add_argument("--qos-depth", type=int, default=1000, help="history depth of the subscriptions")
    p.add_argument(
        "--chunk-interval-s",
        type=float,
        default=0.5,
        help="write (and fsync) a chunk at least this often: the data at risk on a crash",
    )
    p.add_argument("--chunk-size", type=int, default=4 * 2**20, help="maximum chunk size [bytes]")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd", help="chunk compression")
    p.add_argument("--no-fsync", action="store_true", help="do not fsync chunks (SIGKILL-safe, not power-loss-safe)")
    p.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    p.add_argument("--max-duration-s", type=float, default=None, help="stop after this long")
    p.add_argument("--no-status", action="store_true", help=f"do not publish RigStatus on {STATUS_TOPIC}")
    args = p.parse_args(argv)
    problem = _invalid_argument(args)
    if problem is not None:
        raise RecorderError(problem)
    out = Path(args.output) if args.output else Path(f"rattle_{datetime.now():%Y%m%d_%H%M%S}")
    opts = RecorderOptions(
        output=out,
        topics=tuple(args.topics),
        all_topics=args.all,
        max_queue=args.max_queue,
        qos_depth=args.qos_depth,
        chunk_interval_s=args.chunk_interval_s,
        chunk_size=args.chunk_size,
        compression=args.compression,
        fsync=not args.no_fsync,
        use_sim_time=args.use_sim_time,
        status=not args.no_status,
    )
    opts.max_duration_s = args.max_duration_s  # type: ignore[attr-defined]
    return opts


def _invalid_argument(args: argparse.Namespace) -> str | None:
    """The first recorder argument out of range, as one line naming option and value, or None."""
    import math

    at_least_one = {"--max-queue": args.max_queue, "--qos-depth": args.qos_depth, "--chunk-size": args.chunk_size}
    for name, value in at_least_one.items():
        if value < 1:
            return f"{name} {value}: must be at least 1 (a recorder that can hold no message records nothing)"
    if not (math.isfinite(args.chunk_interval_s) and args.chunk_interval_s > 0):
        return f"--chunk-interval-s {args.chunk_interval_s}: must be a finite time above 0 s"
    if args.max_duration_s is not None and not (math.isfinite(args.max_duration_s) and args.max_duration_s > 0):
        return f"--max-duration-s {args.max_duration_s}: must be a finite time above 0 s"
    return None


def _spin(executor: Any) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``rattle record [-o BAG] [--topics T ... | --all] [options]``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 complete bag, 1 write fault during recording, 2 bad arguments or bag not created.
    """
    try:
        opts = _parse(argv)
    except RecorderError as exc:
        print(f"rattle record: error: {exc}", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from .diagnostics import enable_stack_dumps

    enable_stack_dumps()  # stacks on SIGUSR1 (the launcher, before a SIGKILL)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        if stop.is_set():
            print("[recorder] still draining the queue; please wait", file=sys.stderr, flush=True)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    rec = None
    try:
        rec = Recorder(opts, context=context)
        try:
            rec.open()
        except BagError:
            time.sleep(0.2)  # let the FAULT status go out
            return 2
        print(f"[recorder] recording to {opts.output} (SIGINT/SIGTERM to stop)", flush=True)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(rec.node)
        # The executor spins in its own thread; the main thread only waits for a signal (Python
        # runs signal handlers in the main thread) or the end of --max-duration-s.
        spinner = threading.Thread(target=_spin, args=(executor,), name="executor", daemon=True)
        spinner.start()
        stop.wait(opts.max_duration_s)  # type: ignore[attr-defined]
        rec.settle()
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        rc = rec.close()
        print("\n".join(rec.summary_lines()), flush=True)
        return rc
    finally:
        if rec is not None:
            rec.node.destroy_node()
        context.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
