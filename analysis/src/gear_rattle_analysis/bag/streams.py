"""The 1 kHz streams of a bag in per-sample form, whether recorded per sample or batched.

The servo process publishes its encoder samples and servo commands either one message per
control period (``/encoder/sample`` EncoderSample, ``/servo/command`` ServoCommand: the
default, and every bag recorded before batching existed) or ``batch_size`` at a time
(``/encoder/samples`` EncoderSampleBatch, ``/servo/commands`` ServoCommandBatch; docs/nodes.md,
"Batched streams"). :func:`encoder_samples` and :func:`servo_commands` give the same dict of
numpy arrays for both: the keys of ``BagReader.topic_arrays`` of the per-sample topic
(``header.stamp.sec``, ``header.stamp.nanosec``, ``header.frame_id``, ``hardware_stamp_ns``,
``sequence``, ``drive_angle_rad``, ..., ``log_time_ns``, ``publish_time_ns``) plus ``stamp_ns``
(the header stamp in ns), one element per sample. A bag holding both forms gives both,
concatenated. Samples are in recorded order (log time, then order within a batch).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import topics as suite_topics
from . import BagTopicError

if TYPE_CHECKING:
    from collections.abc import Iterable

    from .reader import BagReader

__all__ = [
    "ENCODER_TOPIC", "ENCODER_BATCH_TOPIC", "COMMAND_TOPIC", "COMMAND_BATCH_TOPIC",
    "ENCODER_TYPE", "ENCODER_BATCH_TYPE", "COMMAND_TYPE", "COMMAND_BATCH_TYPE",
    "encoder_samples", "servo_commands", "flatten_batches", "stream_topics", "per_sample_request",
]

ENCODER_TOPIC, ENCODER_TYPE = suite_topics.ENCODER_SAMPLE
ENCODER_BATCH_TOPIC, ENCODER_BATCH_TYPE = suite_topics.ENCODER_SAMPLES
COMMAND_TOPIC, COMMAND_TYPE = suite_topics.SERVO_COMMAND
COMMAND_BATCH_TOPIC, COMMAND_BATCH_TYPE = suite_topics.SERVO_COMMANDS

# per-sample field -> batch field (same values); the rest of the per-sample fields are per batch
_ENCODER_FIELDS = ("hardware_stamp_ns", "sequence", "counts_drive", "counts_driven", "drive_angle_rad",
                   "driven_angle_rad")
_COMMAND_FIELDS = ("torque_nm", "unsaturated_torque_nm", "tracking_error_rad", "saturated", "state",
                   "encoder_sequence")


def _flat(column: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A decoded sequence field (2-D when all batches are equally long, else an object array of
    1-D arrays) as one 1-D array, with the number of elements of each message."""
    if column.dtype != object:
        n = column.shape[1] if column.ndim == 2 else 1
        return column.reshape(-1), np.full(column.shape[0], n, dtype=np.int64)
    parts = [np.asarray(c) for c in column]
    lengths = np.array([p.size for p in parts], dtype=np.int64)
    return (np.concatenate(parts) if parts else np.zeros(0)), lengths


def flatten_batches(arrays: dict[str, np.ndarray], per_sample: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``topic_arrays`` of a batch topic -> one element per sample.

    ``per_sample`` names the sequence fields; ``stamp_ns`` is always one. Every other column
    (header, ``log_time_ns``, ...) is repeated for each sample of its message. A message whose
    arrays differ in length is refused (``ValueError``).
    """
    stamp, lengths = _flat(arrays["stamp_ns"])
    out = {"stamp_ns": stamp.astype(np.int64)}
    for name in per_sample:
        values, n = _flat(arrays[name])
        if not np.array_equal(n, lengths):
            bad = int(np.argmax(n != lengths))
            raise ValueError(f"batch #{bad}: {name} has {n[bad]} elements, stamp_ns {lengths[bad]}")
        out[name] = values
    for name, column in arrays.items():
        if name in out or name in per_sample:
            continue
        out[name] = np.repeat(column, lengths, axis=0)
    return out


def _per_sample_form(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    arrays = dict(arrays)
    stamp = arrays["header.stamp.sec"].astype(np.int64)  # in place from here: no temporaries per sample
    stamp *= 1_000_000_000
    stamp += arrays["header.stamp.nanosec"]
    arrays["stamp_ns"] = stamp
    return arrays


def _from_batches(arrays: dict[str, np.ndarray], fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    out = flatten_batches(arrays, fields)
    # the per-sample header stamp of each sample (the batch header holds the last one's)
    out["header.stamp.sec"], out["header.stamp.nanosec"] = (a.astype(np.int64) for a in
                                                            np.divmod(out["stamp_ns"], 1_000_000_000))
    return out


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if len(parts) == 1:
        return parts[0]
    keys = [k for k in parts[0] if all(k in p for p in parts[1:])]
    return {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in keys}


def stream_topics(reader: BagReader, kind: str) -> list[str]:
    """The topics of one stream (``"encoder"`` or ``"command"``) that the bag holds, per-sample first."""
    names = {"encoder": (ENCODER_TOPIC, ENCODER_BATCH_TOPIC), "command": (COMMAND_TOPIC, COMMAND_BATCH_TOPIC)}[kind]
    return [t for t in names if t in reader.topics]


_STAMPS = frozenset({"header.stamp.sec", "header.stamp.nanosec"})


def per_sample_request(keep: Iterable[str] | None) -> set[str] | None:
    """The ``fields`` that :func:`encoder_samples` (and :func:`servo_commands`) pass to
    ``BagReader.topic_arrays`` for the per-sample topic when asked for ``keep`` (for
    ``BagReader.preload_topics``)."""
    return None if keep is None else set(keep) | _STAMPS


def _stream(reader: BagReader, single: tuple[str, str], batch: tuple[str, str], fields: tuple[str, ...],
            fix=None, per_batch: tuple[str, ...] = (), keep: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """One stream per sample. ``keep`` (per-sample field names, ``log_time_ns`` and ``publish_time_ns``
    among them if wanted) limits the fields decoded; the header stamps and ``stamp_ns`` always come;
    ``per_batch`` names the batch type's fields that are one per message (repeated for its samples)."""
    wanted = None if keep is None else set(keep)
    parts = []
    if single[0] in reader.topics:
        parts.append(_per_sample_form(reader.topic_arrays(*single, fields=per_sample_request(keep))))
    if batch[0] in reader.topics:
        if wanted is None:
            arrays, per_sample = reader.topic_arrays(*batch), fields
        else:
            per_sample = tuple(f for f in fields if f in wanted)
            per_message = wanted & {*per_batch, "log_time_ns", "publish_time_ns"}
            arrays = reader.topic_arrays(*batch, fields={"stamp_ns", *per_sample, *per_message})
        flat = _from_batches(arrays, per_sample)
        if fix is not None:
            fix(flat)
        parts.append(flat)
    if not parts:
        raise BagTopicError(reader.path, f"no {single[0]} ({single[1]}) nor {batch[0]} ({batch[1]}) in the bag",
                            single[0])
    return _concat(parts)


def _fix_encoder(flat: dict[str, np.ndarray]) -> None:
    if "counts_per_rev" in flat:
        flat["counts_per_rev"] = flat["counts_per_rev"].astype(np.uint32)


def _fix_command(flat: dict[str, np.ndarray]) -> None:
    # per sample, the fault reason of the batch where the command is a fault (state 2), else ""
    reason = flat.pop("fault_reason")
    out = np.empty(reason.size, dtype=object)
    out[:] = ""
    fault = flat["state"] == 2
    out[fault] = reason[fault]
    flat["fault_reason"] = out


def encoder_samples(reader: BagReader, fields: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """All encoder samples of the bag, per sample (see the module docstring).

    Parameters
    ----------
    reader : BagReader
        The bag.
    fields : iterable of str, optional
        Per-sample field names to decode (default all, with the log and publish times), e.g.
        ``("drive_angle_rad", "driven_angle_rad")``; the header stamps and ``stamp_ns`` always
        come. Fewer fields: less memory and time on long bags.

    Raises
    ------
    BagTopicError
        The bag has neither ``/encoder/sample`` nor ``/encoder/samples``.
    """
    return _stream(reader, (ENCODER_TOPIC, ENCODER_TYPE), (ENCODER_BATCH_TOPIC, ENCODER_BATCH_TYPE), _ENCODER_FIELDS,
                   _fix_encoder, per_batch=("counts_per_rev", "header.frame_id"), keep=fields)


def servo_commands(reader: BagReader) -> dict[str, np.ndarray]:
    """All servo commands of the bag, per command (see the module docstring).

    Raises
    ------
    BagTopicError
        The bag has neither ``/servo/command`` nor ``/servo/commands``.
    """
    return _stream(reader, (COMMAND_TOPIC, COMMAND_TYPE), (COMMAND_BATCH_TOPIC, COMMAND_BATCH_TYPE), _COMMAND_FIELDS,
                   _fix_command)
