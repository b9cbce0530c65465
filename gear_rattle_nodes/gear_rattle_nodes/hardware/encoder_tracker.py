"""Sequence and counter tracking of decoded encoder samples (no ROS, no I/O).

:class:`EncoderTracker` turns the stream of :class:`~gear_rattle_nodes.protocol.EncoderSampleDatagram`
into :class:`~gear_rattle_nodes.hardware.interface.EncoderReading`:

* unwraps the int32 hardware counters into unbounded (int64-range) counts and angles in rad
  (``angle = 2 pi counts / counts_per_rev``; 40000 counts/rev on the seed rig), valid as long as a
  shaft turns less than 2**31 counts between two accepted samples (53687 rev at 40000 counts/rev);
* classifies each sample by its uint32 sequence number, with wrap-around
  (:func:`~gear_rattle_nodes.protocol.sequence_delta`):

  - ``0 < d <= window``: accepted; ``d - 1`` samples are missing (a gap, counted, not an error);
  - ``d > window`` (:data:`~gear_rattle_nodes.protocol.SEQUENCE_WINDOW`, 1000): **far ahead**,
    rejected and never adopted on its own;
  - ``d == 0`` or a sequence among the last ``history`` accepted ones: **duplicate**, rejected;
  - ``d < 0`` otherwise: **stale** (arrived after a later one: reordered), rejected;

* after :meth:`EncoderTracker.allow_one_repeat` (the driver calls it when a new session starts)
  the next sample may repeat the last accepted one (``d == 0``): it is accepted again
  (``repeats`` +1), so that the loop answers it again in the new session;
* after ``resync_after_stale`` consecutive stale or far-ahead samples it assumes the controller
  restarted (or the PC lost more than a window of samples), accepts the sample with
  ``resynced=True`` and restarts unwrapping from its raw counters.

Counters add up at all times::

    received == accepted + rejected_duplicate + rejected_stale + rejected_far_ahead

A rejected sample is never returned.  Informational counters (not part of the sum):
``sequence_gaps`` (number of gaps), ``samples_missing`` (their total size), ``resyncs``, ``repeats``,
``stamp_regressions`` (accepted samples whose hardware stamp went backwards).
"""

from __future__ import annotations

from collections import deque

from ..protocol import SEQUENCE_WINDOW, EncoderSampleDatagram, sequence_delta, wrap_int32
from .interface import EncoderReading, angle_rad

__all__ = ["TRACKER_REJECTIONS", "EncoderTracker"]

TRACKER_REJECTIONS = ("rejected_duplicate", "rejected_stale", "rejected_far_ahead")
"""Counter names of the tracker's rejection reasons (they add up with ``accepted`` to ``received``)."""


class EncoderTracker:
    """Unwrap counters and police sequence numbers of one controller's sample stream.

    Parameters
    ----------
    counts_per_rev : int
        Encoder resolution [counts/rev], > 0.
    resync_after_stale : int
        Consecutive stale or far-ahead samples after which the stream is assumed restarted (>= 1).
    history : int
        How many recently accepted sequence numbers are remembered to tell a duplicate from a
        reordered (stale) sample.
    window : int
        Largest forward step of the sequence accepted (>= 1).
    """

    def __init__(
        self, counts_per_rev: int, *, resync_after_stale: int = 16, history: int = 64, window: int = SEQUENCE_WINDOW
    ) -> None:
        if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, int) or counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be a positive integer, got {counts_per_rev!r}")
        if resync_after_stale < 1:
            raise ValueError(f"resync_after_stale must be >= 1, got {resync_after_stale!r}")
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history!r}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window!r}")
        self.window = window
        self.counts_per_rev = counts_per_rev
        self.resync_after_stale = resync_after_stale
        self._history_len = history
        self.reset()

    def reset(self) -> None:
        """Forget the stream (next sample is accepted as the first) and zero the counters."""
        self._counters = {
            "received": 0,
            "accepted": 0,
            "rejected_duplicate": 0,
            "rejected_stale": 0,
            "rejected_far_ahead": 0,
            "sequence_gaps": 0,
            "samples_missing": 0,
            "resyncs": 0,
            "repeats": 0,
            "stamp_regressions": 0,
        }
        self._restart()

    def _restart(self) -> None:
        self._last_sequence: int | None = None
        self._last_raw = (0, 0)
        self._unwrapped = (0, 0)
        self._last_stamp_ns = 0
        self._recent: deque[int] = deque(maxlen=self._history_len)
        self._recent_set: set[int] = set()
        self._consecutive_stale = 0
        self._repeat_allowed = False

    def allow_one_repeat(self) -> None:
        """Let the next sample repeat the last accepted one (a new session re-sends the current
        sample, which a lockstep controller waits to see answered in that session)."""
        self._repeat_allowed = True

    @property
    def counters(self) -> dict[str, int]:
        """A copy of the counters (see the module docstring)."""
        return dict(self._counters)

    @property
    def last_sequence(self) -> int | None:
        """Sequence of the last accepted sample, ``None`` before the first."""
        return self._last_sequence

    def _remember(self, sequence: int) -> None:
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(sequence)
        self._recent_set.add(sequence)

    def update(self, sample: EncoderSampleDatagram, receive_time_ns: int = 0) -> EncoderReading | None:
        """Account for one decoded sample; return its reading, or ``None`` if rejected.

        Parameters
        ----------
        sample : EncoderSampleDatagram
            A sample that passed :func:`~gear_rattle_nodes.protocol.decode`.
        receive_time_ns : int
            PC monotonic receive time [ns], copied into the reading.

        Returns
        -------
        EncoderReading or None
            ``None`` for a duplicate, stale or far-ahead sample.
        """
        c = self._counters
        c["received"] += 1
        seq = sample.sequence
        resynced = False
        missing = 0
        repeat_allowed, self._repeat_allowed = self._repeat_allowed, False
        if self._last_sequence is None:
            raw1, raw2 = sample.counts_drive, sample.counts_driven
            un1, un2 = raw1, raw2
        else:
            d = sequence_delta(seq, self._last_sequence)
            if d == 0 and repeat_allowed:
                c["repeats"] += 1
                d = 1  # accepted as the continuation of itself: nothing missing, counts unchanged
            if d <= 0 or d > self.window:
                if d <= 0 and (d == 0 or seq in self._recent_set):
                    c["rejected_duplicate"] += 1
                    return None
                self._consecutive_stale += 1
                if self._consecutive_stale < self.resync_after_stale:
                    c["rejected_stale" if d <= 0 else "rejected_far_ahead"] += 1
                    return None
                # The controller restarted (or jumped back): start the stream anew here.
                c["resyncs"] += 1
                self._restart()
                resynced = True
                raw1, raw2 = sample.counts_drive, sample.counts_driven
                un1, un2 = raw1, raw2
            else:
                missing = d - 1
                if missing:
                    c["sequence_gaps"] += 1
                    c["samples_missing"] += missing
                raw1, raw2 = sample.counts_drive, sample.counts_driven
                last1, last2 = self._last_raw
                u1, u2 = self._unwrapped
                un1 = u1 + wrap_int32(raw1 - last1)
                un2 = u2 + wrap_int32(raw2 - last2)
                if sample.hardware_stamp_ns < self._last_stamp_ns:
                    c["stamp_regressions"] += 1
        self._consecutive_stale = 0
        self._last_sequence = seq
        self._last_raw = (raw1, raw2)
        self._unwrapped = (un1, un2)
        self._last_stamp_ns = sample.hardware_stamp_ns
        self._remember(seq)
        c["accepted"] += 1
        cpr = self.counts_per_rev
        return EncoderReading(
            hardware_stamp_ns=sample.hardware_stamp_ns,
            sequence=seq,
            raw_counts_drive=raw1,
            raw_counts_driven=raw2,
            counts_drive=un1,
            counts_driven=un2,
            drive_angle_rad=angle_rad(un1, cpr),
            driven_angle_rad=angle_rad(un2, cpr),
            counts_per_rev=cpr,
            status=sample.status,
            applied_torque_nm=sample.applied_torque_nm,
            command_answers_sequence=sample.command_answers_sequence,
            missing_before=missing,
            resynced=resynced,
            receive_time_ns=receive_time_ns,
        )
