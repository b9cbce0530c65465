"""view node: the rig live in Foxglove (the Foxglove SDK's WebSocket server).

``python -m gear_rattle_nodes.view [--host H] [--port P] [--rig-file F]`` (the launcher adds it
for a ``view:`` section or ``--view``); ``./rattle play BAG --view`` serves a bag instead
(:class:`BagView`, Foxglove's playback controls).

* Every topic of :data:`FORWARDED_TOPICS` is forwarded as it is: one Foxglove channel with the
  ``ros2msg`` schema of its message definition (with dependencies, as rosbag2 writes it) and
  message encoding ``cdr``; the subscription takes the serialized bytes (``raw=True``) and hands
  them on unchanged. The 1 kHz streams are subscribed best effort: a slow view never holds back
  the servo's reliable writers.
* The derived channels of :mod:`gear_rattle_analysis.view_data` (DTE against drive angle, periods
  measured vs predicted, per-run means, the sweep map as a ``foxglove.RawImage``, status) are
  computed there; this node decodes the few topics they need and publishes what comes out.
  Node faults also go out as Foxglove status messages.
* Every channel is created on the view's own ``foxglove.Context`` before its server listens: the
  SDK (0.30.3) can advertise a channel created while a client connects and then answer that
  client's subscription with "Unknown channel ID", so the client never gets its messages.
* Safety: the server binds 127.0.0.1 unless told otherwise (another address prints a warning)
  and advertises only the ``time`` capability (``playbackControl`` when serving a bag): no client
  publishing, services or parameters, so nothing that moves the rig can be done through it.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis import view_data
from gear_rattle_analysis.bag import BagError
from gear_rattle_analysis.bag.writer import TypeRegistry

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "FORWARDED_TOPICS", "ViewError", "DerivedChannels", "is_loopback",
           "start_view_server", "forwarded_channels", "LiveView", "open_live_view", "ViewNode", "BagView", "serve_bag", "main"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
FORWARDED_TOPICS: tuple[suite_topics.Topic, ...] = (
    *suite_topics.SUITE_TOPICS, suite_topics.RECORDER_STATUS, suite_topics.CLOCK,
)
"""The suite's topics the view forwards unchanged."""
_STREAMS = {suite_topics.ENCODER_SAMPLE.name, suite_topics.ENCODER_SAMPLES.name, suite_topics.SERVO_COMMAND.name,
            suite_topics.SERVO_COMMANDS.name, suite_topics.SERVO_SETPOINT.name}
_LATCHED = {suite_topics.ANALYSIS_ECCENTRICITY.name, suite_topics.ANALYSIS_MEASUREMENT.name,
            suite_topics.ANALYSIS_PREDICTION.name}


class ViewError(Exception):
    """The view cannot start (address, port, message definitions)."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def start_view_server(host: str, port: int, name: str, playback_time_range: tuple[int, int] | None = None,
                      listener: Any = None, context: Any = None, message_backlog: int | None = None) -> Any:
    """Start the Foxglove WebSocket server, read-only (no client publish, services, parameters).

    Parameters
    ----------
    host : str
        Address to bind; anything but loopback prints a warning on stderr.
    port : int
        TCP port (0: any free port).
    name : str
        Server name shown by Foxglove.
    playback_time_range : tuple of int, optional
        ``(start_ns, end_ns)`` of a bag: adds the ``playbackControl`` capability.
    listener : foxglove.websocket.ServerListener, optional
        Receives the playback control requests.
    context : foxglove.Context, optional
        Channels' context (default: the global one).
    message_backlog : int, optional
        Messages buffered per client (default: the SDK's, 1024).  When a slow client's buffer is
        full, its oldest message is dropped.

    Returns
    -------
    foxglove.websocket.WebSocketServer
        The running server (``.port`` is the bound port).
    """
    import foxglove
    from foxglove.websocket import Capability

    if not is_loopback(host):
        print(f"[view] WARNING: serving on {host}:{port}, not loopback: anyone who can reach this address sees the rig",
              file=sys.stderr, flush=True)
    try:
        return foxglove.start_server(name=name, host=host, port=port, capabilities=[Capability.Time],
                                     playback_time_range=playback_time_range, server_listener=listener,
                                     context=context, message_backlog_size=message_backlog)
    except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types for bind failures
        raise ViewError(f"cannot serve on {host}:{port}: {exc}") from None


def _ros2msg_channel(topic: str, msgtype: str, definition: str, context: Any) -> Any:
    import foxglove

    schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=definition.encode("utf-8"))
    return foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=context)


def forwarded_channels(registry: TypeRegistry, context: Any) -> dict[str, Any]:
    """One ``ros2msg`` / ``cdr`` channel per topic of :data:`FORWARDED_TOPICS`, on ``context``.

    Parameters
    ----------
    registry : TypeRegistry
        Message definitions (with dependencies, as rosbag2 writes them).
    context : foxglove.Context
        The view's context; create the channels before its server starts.

    Returns
    -------
    dict
        Channel by topic name.

    Raises
    ------
    ViewError
        A message definition is missing.
    """
    channels = {}
    for topic in FORWARDED_TOPICS:
        try:
            definition = registry.definition(topic.msgtype)
        except BagError as exc:
            raise ViewError(f"topic {topic.name}: {exc}") from None
        channels[topic.name] = _ros2msg_channel(topic.name, topic.msgtype, definition, context)
    return channels


@dataclass
class LiveView:
    """The live view's server and channels, and the context that keeps them open.

    A ``foxglove.Context`` that is collected closes its channels and its server advertises nothing,
    so whoever serves keeps this object.
    """

    context: Any
    server: Any
    channels: dict[str, Any]
    """Forwarded channels by topic (:func:`forwarded_channels`)."""
    derived: DerivedChannels


def open_live_view(host: str, port: int, name: str, registry: TypeRegistry | None = None,
                   message_backlog: int | None = None) -> LiveView:
    """The live view's channels on a fresh context, then its server (in that order).

    Parameters
    ----------
    host, port, name : str, int, str
        As :func:`start_view_server`.
    registry : TypeRegistry, optional
        Message definitions (default: the installed ones).
    message_backlog : int, optional
        As :func:`start_view_server`.

    Returns
    -------
    LiveView

    Raises
    ------
    ViewError
        A missing message definition, or the address cannot be served.
    """
    import foxglove

    context = foxglove.Context()
    channels = forwarded_channels(registry or TypeRegistry(), context)
    derived = DerivedChannels(context)
    derived.server = start_view_server(host, port, name, context=context, message_backlog=message_backlog)
    return LiveView(context, derived.server, channels, derived)


class DerivedChannels:
    """The Foxglove channels of the derived view data, and their publishing.

    Parameters
    ----------
    context : foxglove.Context
        Channels' context (the caller keeps it); create them before its server starts, then set
        :attr:`server`.
    """

    def __init__(self, context: Any) -> None:
        import foxglove
        from foxglove.channels import RawImageChannel

        self.server: Any = None
        """The running server (status messages go out through it)."""
        self.json = {topic: foxglove.Channel(topic, schema=schema, context=context)
                     for topic, schema in view_data.JSON_SCHEMAS.items()}
        self.map = RawImageChannel(view_data.MAP_TOPIC, context=context)

    def publish(self, outputs: list[view_data.ViewOutput]) -> None:
        """Log each output on its channel at its log time."""
        from foxglove.messages import RawImage, Timestamp

        for out in outputs:
            if out.topic == view_data.MAP_TOPIC:
                img = out.payload
                sec, nsec = divmod(out.log_time_ns, 1_000_000_000)
                msg = RawImage(timestamp=Timestamp(sec, nsec), frame_id="sweep_map", width=img.width_px,
                               height=img.height_px, encoding="rgb8", step=img.step_bytes, data=img.rgb)
                self.map.log(msg, log_time=out.log_time_ns)
            else:
                self.json[out.topic].log(out.json_bytes(), log_time=out.log_time_ns)

    def publish_status_changes(self, changes: list[dict[str, Any]]) -> None:
        """Node faults as Foxglove status messages (one per node, replaced on change, removed when OK)."""
        from foxglove import StatusLevel

        for entry in changes:
            sid = f"node:{entry['node']}"
            if entry["level"] == 0:
                self.server.remove_status([sid])
                continue
            level = StatusLevel.Error if entry["level"] >= 2 else StatusLevel.Warning
            text = f"{entry['node']}: {'; '.join(entry['faults']) or entry['detail'] or 'degraded'}"
            self.server.publish_status(text, level, id=sid)
        changes.clear()


def _backlash_rad(rig_file: str) -> float:
    from gear_rattle_analysis.params import GearRig, load_rig

    return (load_rig(rig_file).rig if rig_file else GearRig()).backlash_rad


def _node_base():
    from rclpy.node import Node

    return Node


class ViewNode(_node_base()):  # type: ignore[misc]
    """ROS node ``view``: forwards the suite's topics to Foxglove and adds the derived channels.

    Parameters
    ----------
    live : LiveView
        The running server and its channels (:func:`open_live_view`).
    rig_file : str
        Rig file (the backlash sets the map's colour scale); "" = the default rig.
    """

    def __init__(self, live: LiveView, rig_file: str = "", **kwargs: Any) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from .recorder import RecorderError, import_message_class

        super().__init__("view", **kwargs)
        self.live = live
        self.view = view_data.SweepView(_backlash_rad(rig_file))
        self.forwarded = {t.name: 0 for t in FORWARDED_TOPICS}
        self._lock = threading.Lock()
        qos = {
            "stream": QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.BEST_EFFORT),
            "latched": QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL),
            "other": QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE),
        }
        for topic in FORWARDED_TOPICS:
            try:
                cls = import_message_class(topic.msgtype)
            except RecorderError as exc:
                raise ViewError(f"topic {topic.name}: {exc}") from None
            channel = live.channels[topic.name]
            kind = "stream" if topic.name in _STREAMS else "latched" if topic.name in _LATCHED else "other"
            self.create_subscription(cls, topic.name, self._forwarder(topic.name, cls, channel), qos[kind], raw=True)
        self.get_logger().info(f"view: {len(FORWARDED_TOPICS)} topics forwarded on ws://:{live.server.port}")

    def _forwarder(self, topic: str, cls: type, channel: Any):
        from rclpy.serialization import deserialize_message

        decoded = topic in view_data.DECODED_TOPICS
        is_clock = topic == suite_topics.CLOCK.name
        clock = self.get_clock()

        def on_message(data: bytes) -> None:
            now_ns = clock.now().nanoseconds
            channel.log(data, log_time=now_ns)
            self.forwarded[topic] += 1
            if is_clock:
                self.live.server.broadcast_time(now_ns)
            if decoded:
                outputs = self.view.on_message(topic, deserialize_message(data, cls), now_ns)
                self.live.derived.publish(outputs)
                if self.view.status_changes:
                    self.live.derived.publish_status_changes(self.view.status_changes)

        return on_message


def _lower_priority(nice: int, sched_idle: bool) -> None:
    """Before any thread starts (the SDK's and rclpy's inherit it): ``nice`` and / or SCHED_IDLE."""
    try:
        if nice:
            os.nice(nice)
        if sched_idle:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except OSError as exc:
        print(f"[view] --nice {nice} / --sched-idle ignored: {exc}", file=sys.stderr)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m gear_rattle_nodes.view",
                                description="Serve the suite's topics and the derived view channels to Foxglove.")
    p.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST})")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; 0 = any)")
    p.add_argument("--rig-file", default="", help="rig file (the backlash scales the map)")
    p.add_argument("--name", default="gear rattle rig", help="server name shown by Foxglove")
    p.add_argument("--nice", type=int, default=0, help="lower this process's CPU priority by N (an observer)")
    p.add_argument("--message-backlog", type=int, default=None,
                   help="messages buffered per client; a slow client loses its oldest beyond (default: the SDK's, 1024)")
    p.add_argument("--sched-idle", action="store_true",
                   help="run under SCHED_IDLE: only on CPU time no normal task wants (never preempts the servo loop)")
    return p.parse_known_args(argv)[0]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the view node until SIGINT / SIGTERM; 2 for a bad address or port (one line).

    Parameters
    ----------
    argv : sequence of str, optional
        Program name, options, then ROS arguments (default ``sys.argv``).

    Returns
    -------
    int
        Exit status.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .diagnostics import enable_stack_dumps

    argv = list(sys.argv if argv is None else argv)
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    args = _parse(own)
    if not 0 <= args.port <= 65535:
        print(f"view: error: option --port = {args.port}: expected a TCP port in [0, 65535]", file=sys.stderr)
        return 2
    if args.message_backlog is not None and args.message_backlog < 1:
        print(f"view: error: option --message-backlog = {args.message_backlog}: expected at least 1", file=sys.stderr)
        return 2
    _lower_priority(args.nice, args.sched_idle)
    enable_stack_dumps()
    try:
        live = open_live_view(args.host, args.port, args.name, message_backlog=args.message_backlog)
    except ViewError as exc:
        print(f"view: error: {exc}", file=sys.stderr)
        return 2
    print(f"[view] serving on ws://{args.host}:{live.server.port}", flush=True)
    rclpy.init(args=argv)
    executor = SingleThreadedExecutor()
    node = None
    try:
        node = ViewNode(live, args.rig_file)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ViewError as exc:
        print(f"view: error: {exc}", file=sys.stderr)
        return 2
    finally:
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            print(f"[view] forwarded {sum(node.forwarded.values())} messages", flush=True)
            node.destroy_node()
        live.server.stop()
        rclpy.try_shutdown()
    return 0


def _playback_listener(on_request: Any) -> Any:
    """A ServerListener that answers playback control requests with ``on_request`` (nothing else)."""
    from foxglove.websocket import ServerListener

    class _PlaybackListener(ServerListener):
        def on_playback_control_request(self, playback_control_request: Any) -> Any:
            return on_request(playback_control_request)

    return _PlaybackListener()


class BagView:
    """A recorded bag served to Foxglove with its time range and playback controls.

    Play, pause, seek and speed come from the client (``playbackControl``); the bag's messages are
    logged on channels with the bag's own schemas, at their log times, paced by the speed; the
    derived channels are computed from the bag's messages as in the live view.

    Parameters
    ----------
    bag : path-like
        Bag directory or ``.mcap`` file.
    host, port : str, int
        Where to serve.
    """

    def __init__(self, bag: os.PathLike | str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
        import foxglove

        from gear_rattle_analysis.bag.reader import BagReader
        from gear_rattle_analysis.params import GearRig

        self.reader = BagReader(bag)
        self.start_ns, self.end_ns = int(self.reader.start_ns), int(self.reader.end_ns)
        self.topics = sorted(self.reader.topics)
        self.msgtypes = {t: self.reader.topic(t).msgtype for t in self.topics}
        self._cond = threading.Condition()
        self.playing, self.speed, self.position_ns = False, 1.0, self.start_ns
        self._generation = 0
        self.stop_event = threading.Event()
        # every channel before the server listens (see the module notes); the context is held, as a
        # collected context closes its channels
        context = self.context = foxglove.Context()
        self.channels = {t: _ros2msg_channel(t, self.msgtypes[t], self.reader.types.definition(self.msgtypes[t]),
                                             context) for t in self.topics}
        self.derived = DerivedChannels(context)
        self.server = start_view_server(host, port, f"gear rattle bag {Path(bag).name}",
                                        playback_time_range=(self.start_ns, self.end_ns),
                                        listener=_playback_listener(self.on_playback_control_request), context=context)
        self.derived.server = self.server
        self.backlash_rad = GearRig().backlash_rad
        self.view = view_data.SweepView(self.backlash_rad)
        self.published = 0

    def on_playback_control_request(self, request: Any) -> Any:
        """Play / pause / seek / speed from the client; returns the new playback state."""
        from foxglove.websocket import PlaybackCommand, PlaybackState

        with self._cond:
            did_seek = request.seek_time is not None
            if did_seek:
                self.position_ns = min(max(int(request.seek_time), self.start_ns), self.end_ns)
            self.playing = request.playback_command == PlaybackCommand.Play
            if request.playback_speed > 0:
                self.speed = float(request.playback_speed)
            self._generation += 1
            self._cond.notify_all()
            return PlaybackState(status=self._status(), current_time=self.position_ns, playback_speed=self.speed,
                                 did_seek=did_seek, request_id=request.request_id)

    def _status(self) -> Any:
        from foxglove.websocket import PlaybackStatus

        if self.position_ns >= self.end_ns:
            return PlaybackStatus.Ended
        return PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused

    # -- playback ------------------------------------------------------------------------------
    def _decode(self, topic: str, data: bytes) -> Any:
        return self.reader.types.typestore.deserialize_cdr(data, self.msgtypes[topic])

    def _reseed(self, until_ns: int) -> None:
        """After a seek: the derived state from the low-rate topics before ``until_ns``."""
        self.view = view_data.SweepView(self.backlash_rad)
        low_rate = [t for t in self.topics if t in view_data.DECODED_TOPICS and t not in _STREAMS]
        outputs: dict[str, view_data.ViewOutput] = {}
        if low_rate and until_ns > self.start_ns:
            for m in self.reader.raw_messages(low_rate, end_ns=until_ns - 1):
                for out in self.view.on_message(m.topic, self._decode(m.topic, m.data), m.log_time_ns):
                    outputs[out.topic] = out  # the last of each derived topic is what the panels show
        self.derived.publish(list(outputs.values()))

    def _play_from(self, generation: int) -> None:
        """Play from the current position until paused, seeked or at the end."""
        with self._cond:
            b0, speed = self.position_ns, self.speed
        w0 = time.monotonic()
        last_time_ns = 0
        for m in self.reader.raw_messages(self.topics, start_ns=b0):
            target = w0 + (m.log_time_ns - b0) / 1e9 / speed
            with self._cond:
                while not self.stop_event.is_set() and self._generation == generation:
                    wait_s = target - time.monotonic()
                    if wait_s <= 0:
                        break
                    self._cond.wait(min(wait_s, 0.05))
                if self._generation != generation or self.stop_event.is_set():
                    return
                self.position_ns = m.log_time_ns
            self.channels[m.topic].log(m.data, log_time=m.log_time_ns)
            self.published += 1
            if m.topic in view_data.DECODED_TOPICS:
                self.derived.publish(self.view.on_message(m.topic, self._decode(m.topic, m.data), m.log_time_ns))
                self.derived.publish_status_changes(self.view.status_changes)
            if m.log_time_ns - last_time_ns >= 50_000_000:
                self.server.broadcast_time(m.log_time_ns)
                last_time_ns = m.log_time_ns
        with self._cond:
            if self._generation == generation:
                self.position_ns, self.playing = self.end_ns, False
        self._broadcast_state(did_seek=False)

    def _broadcast_state(self, did_seek: bool) -> None:
        from foxglove.websocket import PlaybackState

        with self._cond:
            state = PlaybackState(status=self._status(), current_time=self.position_ns, playback_speed=self.speed,
                                  did_seek=did_seek, request_id=None)
        self.server.broadcast_playback_state(state)
        self.server.broadcast_time(state.current_time)

    def run(self) -> int:
        """Serve until :attr:`stop_event` is set; returns the messages published."""
        seen_generation = -1
        while not self.stop_event.is_set():
            with self._cond:
                while self._generation == seen_generation and not self.stop_event.is_set():
                    self._cond.wait(0.2)
                generation, playing, position = self._generation, self.playing, self.position_ns
            if self.stop_event.is_set():
                break
            seen_generation = generation
            self._reseed(position)
            if playing:
                self._play_from(generation)
        return self.published

    def stop(self) -> None:
        """Stop playing and serving."""
        self.stop_event.set()
        with self._cond:
            self._cond.notify_all()
        self.server.stop()


def serve_bag(bag: os.PathLike | str, host: str, port: int) -> int:
    """``rattle play BAG --view``: serve the bag until SIGINT / SIGTERM; 2 for a bad bag or address."""
    import signal

    try:
        view = BagView(bag, host, port)
    except (BagError, ViewError) as exc:
        print(f"rattle play: error: {exc}", file=sys.stderr)
        return 2

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: view.stop_event.set())
    print(f"[view] serving {bag} ({(view.end_ns - view.start_ns) / 1e9:.3f} s, {len(view.topics)} topics) on "
          f"ws://{host}:{view.server.port}; open it in Foxglove and use the playback controls", flush=True)
    try:
        n = view.run()
    finally:
        view.stop()
    print(f"[view] published {n} messages", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
