"""Player node: the suite's own ``ros2 bag play`` for rosbag2 (MCAP) bags.

``./rattle play BAG [--rate R] [--topics T ...] [--start-offset-s S] [--loop]``;
``./rattle play BAG --view [--view-host H] [--view-port P]`` serves the bag to Foxglove instead
(``gear_rattle_nodes.view.BagView``: its time range, Foxglove's play / pause / seek / speed; no ROS).

- Publishes the stored CDR bytes unchanged (``Publisher.publish(bytes)``) through publishers of
  the recorded types; the classes are imported as ``<pkg>.msg.<Type>`` (``rosidl_runtime_py``
  is not among the wheels). Before playing, each topic's recorded type hash is compared with
  the installed definition, so that a bag recorded with another version of a message is
  refused instead of replayed as garbage.
- Publishes ``/clock`` (``rosgraph_msgs/msg/Clock``) with the bag time: at the start, then
  every ``1/--clock-hz`` of bag time (ticking while waiting for the next message, and right
  before a message when the last tick is that old), and at the end. Within one pass ``/clock`` is
  monotonic; with ``--loop`` it starts again at every pass, as rosbag2's does.
- Timing: message at bag time ``t`` goes out at wall time ``W0 + (t - B0) / rate``; ``B0`` is
  the bag start plus ``--start-offset-s``. Publisher QoS follows the recorded offered QoS
  (reliability, durability), with a history deep enough for bursts.
- Exits at the end (status 0), or replays forever with ``--loop``; SIGINT/SIGTERM stop it.
  Missing bag, corrupt bag, unknown topic, unimportable or mismatching type: one line on
  stderr naming file/topic/type, exit status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis.bag import BagError, BagTypeError
from gear_rattle_analysis.bag.reader import BagReader
from gear_rattle_analysis.bag.writer import TypeRegistry

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["Player", "PlayerError", "PlayerOptions", "check_bag", "main"]


_CLOCK_CDR = struct.Struct("<BBHiI")


class PlayerError(Exception):
    """The player cannot play this bag (types not importable or mismatching)."""


@dataclass
class PlayerOptions:
    """Options of :class:`Player`."""

    bag: Path
    rate: float = 1.0
    topics: tuple[str, ...] = ()
    start_offset_s: float = 0.0
    duration_s: float | None = None
    """Play at most this much bag time from the start offset (None: to the end)."""
    loop: bool = False
    clock: bool = True
    clock_hz: float = 100.0
    delay_s: float = 0.3
    wait_for_subscribers_s: float = 0.0
    qos_depth: int = 1000
    check_types: bool = True
    node_name: str = "player"


def _recorded_qos(text: str) -> dict[str, Any]:
    try:
        items = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        items = []
    return items[0] if isinstance(items, list) and items and isinstance(items[0], dict) else {}


def check_bag(options: PlayerOptions, registry: TypeRegistry | None = None) -> tuple[BagReader, list, list]:
    """Open the bag and check everything the player needs, before any ROS is started.

    Parameters
    ----------
    options : PlayerOptions
        Bag, topics, rate, type check.
    registry : TypeRegistry, optional
        Installed definitions for the type check.

    Returns
    -------
    tuple
        The reader, the TopicInfo of every topic to play, and their message classes.

    Raises
    ------
    BagError
        Bag missing or corrupt, topic missing.
    PlayerError
        Bad rate, type not importable, or recorded definition differing from the installed one.
    """
    from .recorder import RecorderError, import_message_class

    if options.rate <= 0:
        raise PlayerError(f"--rate must be positive, got {options.rate}")
    reader = BagReader(options.bag)
    topics = list(options.topics) or sorted(reader.topics)
    infos = [reader.topic(t) for t in topics]
    if options.check_types:
        registry = registry or TypeRegistry()
        for info in infos:
            if not info.type_hash:
                continue
            try:
                installed = registry.type_hash(info.msgtype)
            except BagError as exc:
                raise PlayerError(f"{options.bag}: topic {info.name}: {exc.reason}") from None
            if installed != info.type_hash:
                raise PlayerError(
                    f"{options.bag}: topic {info.name}: recorded {info.msgtype} differs from the "
                    f"installed definition (type hash {info.type_hash[:18]}... vs {installed[:18]}...)"
                )
    classes = []
    for info in infos:
        try:
            classes.append(import_message_class(info.msgtype))
        except RecorderError as exc:
            raise PlayerError(f"{options.bag}: topic {info.name}: {exc}") from None
    return reader, infos, classes


class Player:
    """Replay a bag into the graph.

    Parameters
    ----------
    options : PlayerOptions
        What to play and how.
    registry : TypeRegistry, optional
        Installed definitions, for the type check.
    context : rclpy.context.Context, optional
        Context of the node (default: the global one).

    Raises
    ------
    BagError
        Bag missing or corrupt, topic missing.
    PlayerError
        A type is not importable or differs from the recorded one.
    """

    def __init__(self, options: PlayerOptions, registry: TypeRegistry | None = None, context: Any = None) -> None:
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.options = options
        self.reader, infos, classes = check_bag(options, registry)
        topics = [i.name for i in infos]
        self.node = Node(options.node_name, context=context)
        self.publishers: dict[str, Any] = {}
        for info, cls in zip(infos, classes):
            q = _recorded_qos(info.offered_qos_profiles)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=max(options.qos_depth, int(q.get("depth", 0) or 0)),
                reliability=(
                    ReliabilityPolicy.BEST_EFFORT
                    if str(q.get("reliability")) in ("best_effort", "2")
                    else ReliabilityPolicy.RELIABLE
                ),
                durability=(
                    DurabilityPolicy.TRANSIENT_LOCAL
                    if str(q.get("durability")) in ("transient_local", "1")
                    else DurabilityPolicy.VOLATILE
                ),
            )
            self.publishers[info.name] = self.node.create_publisher(cls, info.name, qos)
        self.topics = topics
        self.clock_pub = None
        if options.clock:
            from rosgraph_msgs.msg import Clock

            self._Clock = Clock
            self.clock_pub = self.node.create_publisher(Clock, suite_topics.CLOCK.name, 10)
        self.stop = threading.Event()
        self.published = 0
        self.clock_published = 0
        self.last_pass = (0.0, 0.0)

    def _publish_clock(self, t_ns: int) -> None:
        if self.clock_pub is None:
            return
        # rosgraph_msgs/Clock is one builtin_interfaces/Time: CDR little-endian header, int32, uint32.
        # Packing the 12 bytes takes < 1 us; building the Python message took ~80 us per tick here.
        sec, nsec = divmod(t_ns, 1_000_000_000)
        self.clock_pub.publish(_CLOCK_CDR.pack(0, 1, 0, sec, nsec))
        self.clock_published += 1

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until every publisher has at least one subscription.

        Parameters
        ----------
        timeout_s : float
            Give up after this long.

        Returns
        -------
        bool
            True when all publishers are matched.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.stop.is_set():
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return True
            time.sleep(0.01)
        return False

    def play_once(self) -> int:
        """Play the bag once.

        Returns
        -------
        int
            Messages published.
        """
        o = self.options
        r = self.reader
        b0 = r.start_ns + int(round(o.start_offset_s * 1e9))
        end_ns = r.end_ns if o.duration_s is None else min(r.end_ns, b0 + int(round(o.duration_s * 1e9)))
        stop_ns = None if o.duration_s is None else end_ns + 1  # the window's last instant included
        clock_step = int(1e9 / o.clock_hz) if o.clock_hz > 0 else 2**62
        pubs = self.publishers
        rate = o.rate
        w0 = time.monotonic()
        last_clock = None
        n = 0
        self._publish_clock(b0)
        last_clock = b0
        for m in r.raw_messages(self.topics, start_ns=b0, end_ns=stop_ns):
            if self.stop.is_set():
                break
            t = m.log_time_ns
            target = w0 + (t - b0) / 1e9 / rate
            # /clock ticks while waiting for a message that is due later
            while True:
                now = time.monotonic()
                if now >= target or self.stop.is_set():
                    break
                next_clock = last_clock + clock_step
                if next_clock < t:
                    clock_wall = w0 + (next_clock - b0) / 1e9 / rate
                    if clock_wall <= now:
                        self._publish_clock(next_clock)
                        last_clock = next_clock
                        continue
                    time.sleep(min(clock_wall, target) - now)
                else:
                    time.sleep(target - now)
            if t - last_clock >= clock_step:
                self._publish_clock(t)
                last_clock = t
            pubs[m.topic].publish(m.data)
            n += 1
        if last_clock is not None and not self.stop.is_set():
            self._publish_clock(max(last_clock, end_ns))
        self.published += n
        self.last_pass = ((max(last_clock, end_ns) - b0) / 1e9, time.monotonic() - w0)
        return n

    def run(self) -> int:
        """Wait as configured, play once or loop until stopped.

        Returns
        -------
        int
            Messages published in total.
        """
        o = self.options
        if o.wait_for_subscribers_s > 0 and not self.wait_for_subscribers(o.wait_for_subscribers_s):
            self.node.get_logger().warning("not every topic has a subscriber; playing anyway")
        if o.delay_s > 0:
            self.stop.wait(o.delay_s)
        while not self.stop.is_set():
            self.play_once()
            if not o.loop:
                break
        return self.published


@dataclass(frozen=True)
class _ViewRequest:
    """``--view``: serve the bag to Foxglove."""

    bag: Path
    host: str
    port: int


def _parse(argv: Sequence[str] | None) -> PlayerOptions | _ViewRequest:
    p = argparse.ArgumentParser(
        prog="rattle play", description="Replay a rosbag2 (MCAP) bag into the graph, with /clock."
    )
    p.add_argument("bag", help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="playback rate factor (2 = twice as fast)")
    p.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="play these topics only")
    p.add_argument("--start-offset-s", type=float, default=0.0, help="skip this much of the bag")
    p.add_argument("--duration-s", type=float, default=None,
                   help="play at most this much of the bag after the start offset (default: to the end)")
    p.add_argument("-l", "--loop", action="store_true", help="play again and again")
    p.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    p.add_argument("--clock-hz", type=float, default=100.0, help="/clock rate in bag time [Hz]")
    p.add_argument("--delay-s", type=float, default=0.3, help="wait after creating the publishers (discovery)")
    p.add_argument(
        "--wait-for-subscribers-s",
        type=float,
        default=0.0,
        help="wait up to this long for every topic to have a subscriber",
    )
    p.add_argument("--no-type-check", action="store_true", help="play even if installed types differ")
    p.add_argument("--view", action="store_true",
                   help="serve the bag to Foxglove with playback controls (WebSocket) instead of playing it into ROS")
    p.add_argument("--view-host", default="127.0.0.1", help="--view: address to bind (default 127.0.0.1)")
    p.add_argument("--view-port", type=int, default=8765, help="--view: TCP port (default 8765; 0 = any)")
    a = p.parse_args(argv)
    if a.view:
        if not 0 <= a.view_port <= 65535:
            raise PlayerError(f"option --view-port = {a.view_port}: expected a TCP port in [0, 65535]")
        return _ViewRequest(Path(a.bag), a.view_host, a.view_port)
    for option, value in (("--rate", a.rate), ("--start-offset-s", a.start_offset_s), ("--clock-hz", a.clock_hz),
                          ("--delay-s", a.delay_s), ("--wait-for-subscribers-s", a.wait_for_subscribers_s)):
        if not math.isfinite(value):
            raise PlayerError(f"option {option} = {value!r}: must be finite")
    if a.duration_s is not None and not (math.isfinite(a.duration_s) and a.duration_s > 0):
        raise PlayerError(f"option --duration-s = {a.duration_s!r}: must be a positive number of seconds")
    return PlayerOptions(
        bag=Path(a.bag),
        rate=a.rate,
        topics=tuple(a.topics),
        start_offset_s=a.start_offset_s,
        duration_s=a.duration_s,
        loop=a.loop,
        clock=not a.no_clock,
        clock_hz=a.clock_hz,
        delay_s=a.delay_s,
        wait_for_subscribers_s=a.wait_for_subscribers_s,
        check_types=not a.no_type_check,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``rattle play BAG [options]``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 after playing, 2 for a bag or type problem (one line on stderr).
    """
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        opts = _parse(argv)
        if isinstance(opts, _ViewRequest):
            from .view import serve_bag

            return serve_bag(opts.bag, opts.host, opts.port)
        check_bag(opts)  # fail fast, before starting ROS
    except (BagError, PlayerError) as exc:
        print(f"rattle play: error: {exc}", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    player = None
    try:
        try:
            player = Player(opts, context=context)
        except (BagError, PlayerError, BagTypeError) as exc:
            print(f"rattle play: error: {exc}", file=sys.stderr)
            return 2

        def on_signal(signum: int, _frame: object) -> None:
            player.stop.set()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        try:
            n = player.run()
        except BagError as exc:
            print(f"rattle play: error: {exc}", file=sys.stderr)
            return 2
        bag_s, wall_s = player.last_pass
        print(
            f"[player] published {n} messages from {opts.bag} ({player.clock_published} /clock); "
            f"last pass: {bag_s:.3f} s of bag in {wall_s:.3f} s",
            flush=True,
        )
        time.sleep(0.2)  # let reliable writers hand over the last samples
        return 0
    finally:
        if player is not None:
            player.node.destroy_node()
        context.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
