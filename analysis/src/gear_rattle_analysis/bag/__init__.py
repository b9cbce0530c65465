"""Bag tools of the gear rattle suite: rosbag2 bags in MCAP storage without the ``ros2`` CLI.

ROS 2 Kilted from pip wheels has no ``rosbag2``; this package writes, reads, inspects and
recovers rosbag2 bags itself. A bag is a directory ``<name>/`` holding ``metadata.yaml`` and
``<name>_0.mcap`` (the layout ``ros2 bag record -s mcap`` writes), so ``ros2 bag``, Foxglove,
PlotJuggler, rosbags and the mcap readers open it.

Modules
-------
writer
    :class:`~gear_rattle_analysis.bag.writer.BagWriter` (time-bounded chunks, rosbag2 metadata)
    and :class:`~gear_rattle_analysis.bag.writer.TypeRegistry` (message definitions from the
    installed ``.msg`` files).
reader
    :class:`~gear_rattle_analysis.bag.reader.BagReader`: iterate messages or load whole topics
    as numpy arrays (vectorised CDR decoding).
flat
    :func:`~gear_rattle_analysis.bag.flat.decode_flat_topics`: one-pass decoding of types
    without sequences (a compiled walk per message), used by the reader.
index
    :func:`~gear_rattle_analysis.bag.index.index_mcap`: where an MCAP file's records are (the
    summary's chunk indexes when complete, else a scan of the data section).
recover
    ``bag recover``: rebuild a readable bag from what a killed recorder left on disk.
info
    ``bag info``: summary of a bag, one clear line for broken ones.
cli
    ``rattle bag {info,recover}``: dispatches to the two.

This module imports nothing heavy; it only holds the error classes shared by the others.
"""

from __future__ import annotations

from ..errors import BadInputError

__all__ = [
    "BagBusyError",
    "BagCorruptError",
    "BagError",
    "BagExistsError",
    "BagNotFoundError",
    "BagTopicError",
    "BagTypeError",
    "BagWriteError",
]


class BagError(BadInputError):
    """Any problem with a bag; the message is one line naming file, topic/field and reason.

    Parameters
    ----------
    path : str or os.PathLike
        The bag directory or file concerned.
    reason : str
        What is wrong, as one sentence.
    topic : str, optional
        Topic (or field) concerned, if any.
    """

    def __init__(self, path: object, reason: str, topic: str | None = None) -> None:
        where = f"{path}: topic {topic}: " if topic else f"{path}: "
        super().__init__(path, f"topic {topic}" if topic else "<bag>", topic if topic else str(path), reason,
                         message=where + reason)
        self.path = self.source
        self.topic = topic


class BagNotFoundError(BagError):
    """The bag path does not exist or is not a bag."""


class BagCorruptError(BagError):
    """The bag is truncated or corrupt (unreadable records, missing summary, bad metadata)."""


class BagTopicError(BagError):
    """A requested topic is not in the bag."""


class BagTypeError(BagError):
    """A topic has another message type than requested, or its type is unknown."""


class BagExistsError(BagError):
    """The output bag exists already; bags are never overwritten."""


class BagWriteError(BagError):
    """Writing failed (disk full, unwritable path, I/O error)."""


class BagBusyError(BagError):
    """The bag is open for writing (a recording in progress holds its lock)."""

