"""QoS profiles and stream depths shared by the suite's nodes (docs/nodes.md, "Topics and QoS").

The servo process (bridge and servo), the analyser and the forcing generator import these; this
module imports nothing of the suite, so it sits below all of them.

* :func:`stream_qos`: the 1 kHz streams (``/encoder/sample(s)``, ``/servo/command(s)``,
  ``/servo/setpoint``);
* :func:`batch_stream_depth`: the history of a batched stream, in messages, for a depth given in
  samples;
* :func:`latched_qos`: ``/forcing/plan`` (reliable, transient local, depth 1: late joiners get the
  active plan);
* :data:`STATUS_DEPTH`: the history of the RigStatus topics.
"""

from __future__ import annotations

from typing import Any

__all__ = ["STATUS_DEPTH", "MIN_BATCH_STREAM_DEPTH", "batch_stream_depth", "latched_qos", "stream_qos"]

STATUS_DEPTH = 10
"""History depth of ``/encoder/status``, ``/servo/status`` and ``/recorder/status`` [messages]."""

MIN_BATCH_STREAM_DEPTH = 64
"""Smallest history of a batched stream [messages]."""


def batch_stream_depth(stream_depth: int, batch_size: int) -> int:
    """History depth of a batched stream: ``stream_depth`` samples' worth of batches.

    Parameters
    ----------
    stream_depth : int
        Depth of the per-sample stream [samples].
    batch_size : int
        Samples per batch message [1]; 1 or less means per-sample messages.

    Returns
    -------
    int
        Depth in messages: ``stream_depth`` itself without batching, else
        ``ceil(stream_depth / batch_size)`` but at least :data:`MIN_BATCH_STREAM_DEPTH`.
    """
    if batch_size <= 1:
        return int(stream_depth)
    return max(-(-int(stream_depth) // int(batch_size)), MIN_BATCH_STREAM_DEPTH)


def stream_qos(reliable: bool, depth: int) -> Any:
    """QoS of the 1 kHz streams.

    Parameters
    ----------
    reliable : bool
        True: reliable (lockstep: the recorder must not lose samples); False: best effort (real
        time: a slow observer never back-pressures the servo loop).
    depth : int
        Keep-last history depth [messages].

    Returns
    -------
    rclpy.qos.QoSProfile
        Keep last ``depth``, volatile.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos(depth: int = 1) -> Any:
    """Reliable, transient local, keep last ``depth``: a late subscriber gets the last message(s).

    Returns
    -------
    rclpy.qos.QoSProfile
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
