"""The ``gear-rattle-runset/1`` interchange format: reader, writer, validation.

A run-set is a directory holding ``runset.json`` and the CSV files it names::

    {"format": "gear-rattle-runset/1", "description": "free text",
     "rig": {<every GearRig field: teeth, module_m, ..., sample_rate_hz>},
     "runs": [{"id": "r00", "file": "r00.csv", "epsilon_rad": 0.43, "phase_rad": 1.9503,
               "rotation_hz": 1.0, "baseline_s": 20.0, "ramp_s": 2.0, "forcing_s": 40.0}]}

``rig.alignment_rad`` may be null (unknown).  A run is the drive motion of Eq. 1 with the
profile of :class:`gear_rattle_analysis.motion.RunSchedule` (baseline, linear ramp,
forcing); ``phase_rad`` is the commanded phi of Eq. 1 (absolute).  Each CSV has the header
``time_s,drive_angle_rad,driven_angle_rad`` (further columns may follow and are ignored),
one row per sample, time from 0, both angles unwrapped, positive in the direction of gross
rotation, arbitrary zero offsets, quantised.

Every malformed input raises :class:`RunsetError`, whose ``str`` is ONE line naming the
file, the field and the value (the CLI prints it and exits 2).

Bounds on what a run-set can make the analysis hold: ``runset.json`` is a regular file of at
most :data:`MAX_INDEX_BYTES` of UTF-8 JSON; at most :data:`MAX_RUNS` runs, no two naming the
same CSV file, whose sizes add up to at most :data:`MAX_TOTAL_CSV_BYTES` (about 50 million
samples, 14 hours at 1 kHz; the seed's 64-run sweep is 0.2 GB); every CSV a regular file.

CSV reading uses numpy's C tokenizer (``np.loadtxt`` on numpy >= 1.23, measured faster than
``np.fromstring`` and the ``csv`` module here); only when it fails does a slow row-by-row
pass run, to name the offending line and cell.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numba
import numpy as np

from .errors import BadInputError, read_input_text
from .motion import RunSchedule
from .params import GearRig, RigFileError, gear_rig_from_mapping

__all__ = [
    "FORMAT",
    "CSV_COLUMNS",
    "RUN_KEYS",
    "RunsetError",
    "RunArrays",
    "Run",
    "RunSet",
    "load_runset",
    "read_run_csv",
    "write_runset",
    "MIN_BASELINE_REVOLUTIONS",
    "MAX_INDEX_BYTES",
    "MAX_RUNS",
    "MAX_TOTAL_CSV_BYTES",
]

FORMAT = "gear-rattle-runset/1"
INDEX_NAME = "runset.json"
CSV_COLUMNS = ("time_s", "drive_angle_rad", "driven_angle_rad")
RUN_KEYS = ("id", "file", "epsilon_rad", "phase_rad", "rotation_hz", "baseline_s", "ramp_s", "forcing_s")
MIN_BASELINE_REVOLUTIONS = 2.0
MAX_INDEX_BYTES = 16 << 20
MAX_RUNS = 2000
MAX_TOTAL_CSV_BYTES = 2 << 30
_GROSS_RATE_TOLERANCE = 0.1  # measured gross rate within 10 % of 2 pi Omega
# the baseline's measured rotation rate within 0.1 % of rotation_hz (a 0.1 % error moves the forcing by
# 0.4 rad against the eccentricity sinusoid over a minute at 1 Hz; smaller ones are corrected, inputs.py)
ROTATION_RATE_TOLERANCE = 1e-3

# physical ranges of the run fields (unit, low, high, low exclusive)
_RUN_RANGES: dict[str, tuple[str, float, float, bool]] = {
    "epsilon_rad": ("rad", 0.0, 3.0, False),
    "phase_rad": ("rad", -4.0 * math.pi, 4.0 * math.pi, False),
    "rotation_hz": ("Hz", 0.0, 100.0, True),
    "baseline_s": ("s", 0.0, 1e6, True),
    "ramp_s": ("s", 0.0, 1e6, False),
    "forcing_s": ("s", 0.0, 1e6, True),
}


class RunsetError(BadInputError, ValueError):
    """A malformed run-set: ``str`` is one line naming the file, the field and the value."""

    def __init__(self, file: str | os.PathLike, field_name: str, value: Any, reason: str) -> None:
        super().__init__(file, field_name, value, reason)
        self.file = self.source


@dataclass(frozen=True)
class RunArrays:
    """The samples of one run (float64 arrays of equal length)."""

    time_s: np.ndarray
    drive_angle_rad: np.ndarray
    driven_angle_rad: np.ndarray


@dataclass
class Run:
    """One run of a run-set: its metadata and lazily loaded, validated samples.

    Attributes
    ----------
    id, file : str
    epsilon_rad, phase_rad : float
        Forcing amplitude and commanded phase phi of Eq. 1 [rad].
    rotation_hz : float
        Gross rotation rate Omega [Hz].
    baseline_s, ramp_s, forcing_s : float
        Segment durations [s].
    csv_path : Path
        Absolute path of the CSV.
    sample_rate_hz : float
        From the rig block.
    extra : dict
        Unknown keys of the run entry (kept, not interpreted).
    """

    id: str
    file: str
    epsilon_rad: float
    phase_rad: float
    rotation_hz: float
    baseline_s: float
    ramp_s: float
    forcing_s: float
    csv_path: Path
    sample_rate_hz: float
    extra: dict[str, Any] = field(default_factory=dict)
    _arrays: RunArrays | None = field(default=None, repr=False, compare=False)

    @property
    def duration_s(self) -> float:
        """baseline + ramp + forcing [s]."""
        return self.baseline_s + self.ramp_s + self.forcing_s

    def schedule(self) -> RunSchedule:
        """The run as a :class:`motion.RunSchedule` (no spin-up)."""
        return RunSchedule(
            self.epsilon_rad, self.phase_rad, self.rotation_hz, self.baseline_s, self.ramp_s, self.forcing_s, self.id
        )

    def load(self) -> RunArrays:
        """Read and validate the CSV (cached).  Raises RunsetError."""
        if self._arrays is None:
            self._arrays = read_run_csv(self.csv_path, self)
        return self._arrays

    def unload(self) -> None:
        """Drop the cached arrays (memory)."""
        self._arrays = None

    @property
    def time_s(self) -> np.ndarray:
        return self.load().time_s

    @property
    def drive_angle_rad(self) -> np.ndarray:
        return self.load().drive_angle_rad

    @property
    def driven_angle_rad(self) -> np.ndarray:
        return self.load().driven_angle_rad

    def meta(self) -> dict[str, Any]:
        """The run entry as written to runset.json."""
        out = {k: getattr(self, k) for k in RUN_KEYS}
        out.update(self.extra)
        return out


@dataclass
class RunSet:
    """A loaded run-set: directory, description, nominal rig, runs."""

    path: Path
    description: str
    rig: GearRig
    runs: list[Run]
    ignored_rig_keys: tuple[str, ...] = ()  # keys of the rig block this format does not define

    def __iter__(self) -> Iterator[Run]:
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    def run(self, run_id: str) -> Run:
        for r in self.runs:
            if r.id == run_id:
                return r
        raise KeyError(run_id)


# ----------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------
def _index_path(path: str | os.PathLike) -> tuple[Path, Path]:
    p = Path(path)
    if p.is_dir():
        return p, p / INDEX_NAME
    return p.parent, p


def _number(src: str, name: str, value: Any, unit: str, low: float, high: float, low_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RunsetError(src, name, value, f"expected a number in {unit}")
    v = float(value)
    if not math.isfinite(v):
        raise RunsetError(src, name, value, "must be finite")
    if (v <= low if low_open else v < low) or v > high:
        b = "(" if low_open else "["
        raise RunsetError(src, name, value, f"outside the physical range {b}{low:g}, {high:g}] {unit}")
    return v


def _parse_run(src: str, i: int, entry: Any, base: Path, rig: GearRig) -> Run:
    where = f"runs[{i}]"
    if not isinstance(entry, Mapping):
        raise RunsetError(src, where, entry, "expected an object with keys " + ", ".join(RUN_KEYS))
    for key in RUN_KEYS:
        if key not in entry:
            raise RunsetError(src, f"{where}.{key}", None, "missing key")
    run_id = entry["id"]
    if not isinstance(run_id, str) or not run_id.strip():
        raise RunsetError(src, f"{where}.id", run_id, "expected a non-empty string")
    fname = entry["file"]
    if not isinstance(fname, str) or not fname.strip():
        raise RunsetError(src, f"{where}.file", fname, "expected a relative file name")
    pure = PurePosixPath(fname.replace("\\", "/"))
    if pure.is_absolute() or ".." in pure.parts:
        raise RunsetError(src, f"{where}.file", fname, "must be a path inside the run-set directory")
    values: dict[str, float] = {}
    for key, (unit, low, high, low_open) in _RUN_RANGES.items():
        values[key] = _number(src, f"{where}.{key}", entry[key], unit, low, high, low_open)
    revs = values["baseline_s"] * values["rotation_hz"]
    if revs < MIN_BASELINE_REVOLUTIONS:
        raise RunsetError(
            src,
            f"{where}.baseline_s",
            entry["baseline_s"],
            f"baseline too short: {revs:g} revolutions < {MIN_BASELINE_REVOLUTIONS:g} (the eccentricity fit needs them)",
        )
    csv_path = base / pure
    if not csv_path.exists():
        raise RunsetError(src, f"{where}.file", fname, f"file not found in {base}")
    if not csv_path.is_file():
        raise RunsetError(src, f"{where}.file", fname, "not a regular file")
    extra = {k: v for k, v in entry.items() if k not in RUN_KEYS}
    return Run(run_id, fname, csv_path=csv_path, sample_rate_hz=rig.sample_rate_hz, extra=extra, **values)


def _read_index(index: Path, src: str) -> Any:
    """The parsed ``runset.json``: a regular file of bounded size holding UTF-8 JSON."""
    text = read_input_text(index, MAX_INDEX_BYTES, lambda *fact: RunsetError(src, *fact))
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise RunsetError(src, "<file>", index.name, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise RunsetError(src, "<file>", index.name, "JSON nested too deeply") from None
    except ValueError as exc:  # e.g. an integer beyond Python's digit limit
        raise RunsetError(src, "<file>", index.name, f"not valid JSON ({str(exc).splitlines()[0][:60]})") from None


def _parse_runs(src: str, runs_raw: list, base: Path, rig: GearRig) -> list[Run]:
    """Every run entry, with no id or CSV file twice and the CSVs' sizes within MAX_TOTAL_CSV_BYTES."""
    runs: list[Run] = []
    seen: set[str] = set()
    files: dict[tuple[int, int], int] = {}
    total_bytes = 0
    for i, entry in enumerate(runs_raw):
        run = _parse_run(src, i, entry, base, rig)
        if run.id in seen:
            raise RunsetError(src, f"runs[{i}].id", run.id, "duplicate run id")
        seen.add(run.id)
        st = run.csv_path.stat()
        identity = (st.st_dev, st.st_ino)  # the same file under another name or link counts too
        if identity in files:
            raise RunsetError(src, f"runs[{i}].file", run.file, f"the same CSV file as runs[{files[identity]}]")
        files[identity] = i
        total_bytes += st.st_size
        if total_bytes > MAX_TOTAL_CSV_BYTES:
            raise RunsetError(src, f"runs[{i}].file", run.file,
                              f"the CSV files add up to more than {MAX_TOTAL_CSV_BYTES} bytes")
        runs.append(run)
    return runs


def load_runset(path: str | os.PathLike, *, eager: bool = False) -> RunSet:
    """Load and validate a run-set.

    Parameters
    ----------
    path : path-like
        The run-set directory, or its ``runset.json``.
    eager : bool
        Also read and validate every CSV now (default: lazily, on first access).

    Returns
    -------
    RunSet

    Raises
    ------
    RunsetError
        Missing/unreadable index or CSV, invalid JSON, wrong format, missing key, value
        out of its physical range, non-finite, too-short baseline, duplicate run id; with
        ``eager``, any CSV problem (see :func:`read_run_csv`).
    """
    base, index = _index_path(path)
    src = str(index)
    data = _read_index(index, src)
    if not isinstance(data, Mapping):
        raise RunsetError(src, "<top>", type(data).__name__, "expected a JSON object")
    if data.get("format") != FORMAT:
        raise RunsetError(src, "format", data.get("format"), f"expected '{FORMAT}'")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise RunsetError(src, "description", description, "expected a string")
    if "rig" not in data:
        raise RunsetError(src, "rig", None, "missing key")
    if not isinstance(data["rig"], Mapping):
        raise RunsetError(src, "rig", data["rig"], "expected an object")
    rig_block = dict(data["rig"])
    # keys the format does not define (another lab's extra rig data) are ignored, as unknown CSV columns
    # and unknown keys elsewhere are; the analysis notes them
    known_rig_keys = {f.name for f in dataclasses.fields(GearRig)}
    ignored = tuple(str(k) for k in rig_block if k not in known_rig_keys)
    for key in ignored:
        del rig_block[key]
    unknown_alignment = "alignment_rad" in rig_block and rig_block["alignment_rad"] is None
    if unknown_alignment:
        # the format allows null (unknown); params' schema does not yet (its default is pi)
        rig_block["alignment_rad"] = 0.0
    try:
        rig = gear_rig_from_mapping(rig_block, src, required=True)
    except RigFileError as exc:
        raise RunsetError(src, exc.field_name, exc.value, exc.reason) from None
    if unknown_alignment:
        rig = dataclasses.replace(rig, alignment_rad=None)
    runs_raw = data.get("runs")
    if not isinstance(runs_raw, list) or not runs_raw:
        raise RunsetError(src, "runs", runs_raw, "expected a non-empty list of runs")
    if len(runs_raw) > MAX_RUNS:
        raise RunsetError(src, "runs", f"<{len(runs_raw)} runs>", f"at most {MAX_RUNS} runs per run-set")
    runs = _parse_runs(src, runs_raw, base, rig)
    rs = RunSet(base, description, rig, runs, ignored)
    if eager:
        for run in runs:
            run.load()
    return rs


def _diagnose_csv(path: Path, ncols_header: int) -> RunsetError:
    """Slow pass naming the first bad line/cell of a CSV that the fast reader rejected."""
    with open(path, encoding="utf-8", errors="replace") as f:
        next(f)
        for lineno, line in enumerate(f, start=2):
            stripped = line.strip()
            if not stripped:
                return RunsetError(path, f"line {lineno}", line.rstrip("\n"), "empty line")
            cells = stripped.split(",")
            if len(cells) < len(CSV_COLUMNS):
                return RunsetError(
                    path, f"line {lineno}", stripped, f"{len(cells)} cells, the header has {ncols_header}"
                )
            for name, cell in zip(CSV_COLUMNS, cells):
                try:
                    float(cell)
                except ValueError:
                    return RunsetError(path, f"{name} (line {lineno})", cell.strip(), "not a number")
    return RunsetError(path, "<file>", path.name, "unreadable CSV body")


def read_run_csv(path: str | os.PathLike, run: Run | None = None) -> RunArrays:
    """Read one run CSV and validate it (against ``run`` if given).

    Checks: header ``time_s,drive_angle_rad,driven_angle_rad[,...]``; every required cell
    numeric and finite; time starting at 0 (within one sample), strictly increasing, at the
    rig's sample rate (median step within 1 %); long enough for baseline + ramp + forcing
    (short by at most one sample period); angles unwrapped (no step of pi or more) and
    advancing at the gross rate ``2 pi Omega`` within 10 % (catches degrees, rev, sign).

    Raises
    ------
    RunsetError
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            header_raw = f.readline()
    except OSError as exc:
        raise RunsetError(path, "<file>", str(path), f"cannot read: {exc.strerror or exc}") from None
    header = header_raw.decode("utf-8", errors="replace").lstrip("\ufeff").strip()
    names = [h.strip() for h in header.split(",")]
    if tuple(names[:3]) != CSV_COLUMNS:
        raise RunsetError(path, "header", header, "expected 'time_s,drive_angle_rad,driven_angle_rad' first")
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an empty body warns; make it an error
            data = np.loadtxt(
                path, delimiter=",", skiprows=1, usecols=(0, 1, 2), dtype=np.float64, ndmin=2, encoding="utf-8"
            )
    except (ValueError, UserWarning, IndexError):
        with open(path, "rb") as f:
            f.readline()
            if not f.read(1):
                raise RunsetError(path, "time_s", "<no rows>", "the CSV has no samples") from None
        raise _diagnose_csv(path, len(names)) from None
    if data.shape[0] < 2:
        raise RunsetError(path, "time_s", f"<{data.shape[0]} rows>", "too few samples")
    t = np.ascontiguousarray(data[:, 0])
    a1 = np.ascontiguousarray(data[:, 1])
    a2 = np.ascontiguousarray(data[:, 2])
    for name, col in zip(CSV_COLUMNS, (t, a1, a2)):
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise RunsetError(path, f"{name} (line {bad[0] + 2})", float(col[bad[0]]), "must be finite")
    if run is not None:
        _check_against_run(path, run, t, a1, a2)
    else:
        dt = np.diff(t)
        bad = np.flatnonzero(dt <= 0.0)
        if bad.size:
            raise RunsetError(path, f"time_s (line {bad[0] + 3})", float(t[bad[0] + 1]), "time must increase strictly")
    return RunArrays(t, a1, a2)


def _check_against_run(path: Path, run: Run, t: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> None:
    period = 1.0 / run.sample_rate_hz
    if abs(t[0]) > period * (1 + 1e-9):
        raise RunsetError(
            path, "time_s (line 2)", float(t[0]), f"time must start at 0 (within one sample, {period:g} s)"
        )
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        raise RunsetError(path, f"time_s (line {bad[0] + 3})", float(t[bad[0] + 1]), "time must increase strictly")
    med = float(np.median(dt))
    if abs(med / period - 1.0) > 0.01:
        raise RunsetError(
            path,
            "time_s",
            f"median step {med:.6g} s",
            f"does not match rig.sample_rate_hz = {run.sample_rate_hz:g} Hz (step {period:g} s)",
        )
    need = run.duration_s - 1.5 * period  # the last sample within half a period of jitter of its slot
    if t[-1] < need - 1e-9 * max(1.0, need):
        raise RunsetError(
            path,
            "time_s",
            float(t[-1]),
            f"CSV too short: ends before baseline + ramp + forcing = {run.duration_s:g} s (minus 1.5 samples)",
        )
    w = 2.0 * math.pi * run.rotation_hz
    span = float(t[-1] - t[0])
    for name, a in (("drive_angle_rad", a1), ("driven_angle_rad", a2)):
        # a wrap is a step of pi or more beyond the gross rotation over that step (lost samples, a gap
        # the analysis skips with a note, advance the angle by 2 pi Omega dt and are no wrap)
        jump = np.flatnonzero(np.abs(np.diff(a) - w * dt) >= math.pi)
        if jump.size:
            raise RunsetError(
                path,
                f"{name} (line {jump[0] + 3})",
                float(a[jump[0] + 1]),
                "step of pi or more between samples: angles must be unwrapped",
            )
        rate = float(a[-1] - a[0]) / span
        if abs(rate / w - 1.0) > _GROSS_RATE_TOLERANCE:
            raise RunsetError(
                path,
                name,
                f"gross rate {rate:.6g} rad/s",
                f"expected 2 pi rotation_hz = {w:.6g} rad/s within 10 % (wrong unit, sign or rate)",
            )
    # the drive turns at 2 pi Omega (Eq. 1) with no forcing in the baseline: a line fitted there measures
    # Omega to ~1e-5 (quantisation over a few revolutions); a file that is off by more names a wrong rate
    rate_hz = baseline_rotation_hz(t, a1, run.baseline_s)
    if rate_hz is not None and abs(rate_hz / run.rotation_hz - 1.0) > ROTATION_RATE_TOLERANCE:
        raise RunsetError(
            path,
            "rotation_hz",
            run.rotation_hz,
            f"the drive encoder turns at {rate_hz:.6f} rev/s over the baseline ({rate_hz / run.rotation_hz - 1.0:+.3%}; "
            f"more than {ROTATION_RATE_TOLERANCE:.1%} off: wrong rotation_hz, or the time axis is scaled)",
        )


def baseline_rotation_hz(time_s: np.ndarray, drive_angle_rad: np.ndarray, baseline_s: float) -> float | None:
    """The drive's gross rotation rate [rev/s] over the baseline (no forcing there, Eq. 1): the slope of a
    straight line fitted to the drive angle over the baseline's middle 80 % (away from its ends), or
    None when the baseline holds fewer than 20 samples."""
    lo, hi = np.searchsorted(time_s, [0.1 * baseline_s, 0.9 * baseline_s])
    if hi - lo < 20:
        return None
    tt = time_s[lo:hi] - time_s[lo]
    aa = drive_angle_rad[lo:hi] - drive_angle_rad[lo]
    tc = tt - tt.mean()
    slope = float(np.dot(tc, aa - aa.mean()) / np.dot(tc, tc))
    return slope / (2.0 * math.pi)


# ----------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------
def _arrays_of(src: Any) -> dict[str, np.ndarray]:
    if isinstance(src, RunArrays):
        return {k: getattr(src, k) for k in CSV_COLUMNS}
    if isinstance(src, Mapping):
        return dict(src)
    out = {}
    for k in CSV_COLUMNS:
        out[k] = getattr(src, k)
    return out


def _format_csv(columns: list[tuple[str, np.ndarray]]) -> str:
    names = ",".join(n for n, _ in columns)
    lists = [np.asarray(c, dtype=np.float64).tolist() for _, c in columns]
    # repr() of a float is the shortest string that round-trips exactly
    body = "\n".join(",".join(map(repr, row)) for row in zip(*lists))
    return names + "\n" + body + "\n"


@numba.njit(cache=True, nogil=True)
def _format_fixed(data: np.ndarray, decimals: int, buf: np.ndarray) -> int:
    """Write rows of ``data`` (shape (ncols, n)) as ASCII CSV lines into ``buf``; return bytes used.

    Each value is rounded to ``decimals`` decimals (trailing zeros dropped, at least one
    decimal kept).  ``|value| < 1e15`` and finite (checked by the caller).
    """
    ncols = data.shape[0]
    n = data.shape[1]
    scale = 10.0**decimals
    iscale = np.int64(10) ** decimals
    digits = np.empty(24, dtype=np.uint8)
    pos = 0
    for i in range(n):
        for j in range(ncols):
            v = data[j, i]
            if v < 0.0:
                w = -v
            else:
                w = v
            ip = math.floor(w)
            fi = np.int64(round((w - ip) * scale))
            ipi = np.int64(ip)
            if fi >= iscale:
                fi -= iscale
                ipi += 1
            if v < 0.0 and (ipi != 0 or fi != 0):
                buf[pos] = 45  # '-'
                pos += 1
            # integer part
            nd = 0
            if ipi == 0:
                digits[0] = 48
                nd = 1
            while ipi > 0:
                digits[nd] = 48 + ipi % 10
                ipi //= 10
                nd += 1
            for k in range(nd - 1, -1, -1):
                buf[pos] = digits[k]
                pos += 1
            buf[pos] = 46  # '.'
            pos += 1
            # fractional part, zero padded, trailing zeros dropped (keep one)
            for k in range(decimals - 1, -1, -1):
                digits[k] = 48 + fi % 10
                fi //= 10
            last = decimals - 1
            while last > 0 and digits[last] == 48:
                last -= 1
            for k in range(last + 1):
                buf[pos] = digits[k]
                pos += 1
            if j < ncols - 1:
                buf[pos] = 44  # ','
            else:
                buf[pos] = 10  # '\n'
            pos += 1
    return pos


def _format_fixed_body(data: np.ndarray, decimals: int) -> bytes:
    """CSV body of a (ncols, n) float array in fixed point with ``decimals`` digits (numba, ~50x repr)."""
    buf = np.empty(data.shape[0] * data.shape[1] * (decimals + 20) + data.shape[1], dtype=np.uint8)
    used = _format_fixed(np.ascontiguousarray(data, dtype=np.float64), int(decimals), buf)
    return buf[:used].tobytes()


def write_runset(
    path: str | os.PathLike,
    rig: GearRig,
    runs: Sequence[tuple[Mapping[str, Any] | Run, Any]],
    description: str = "",
    *,
    extra_columns: Sequence[str] = (),
    float_decimals: int | None = None,
) -> Path:
    """Write a ``gear-rattle-runset/1`` directory.

    Parameters
    ----------
    path : path-like
        Directory (created if needed).
    rig : GearRig
        The nominal rig block (every field written; ``alignment_rad`` may be None).
    runs : sequence of (meta, arrays)
        ``meta`` a mapping with the keys of :data:`RUN_KEYS` (``file`` optional: defaults to
        ``<id>.csv``) or a :class:`Run`; ``arrays`` a mapping or object with ``time_s``,
        ``drive_angle_rad``, ``driven_angle_rad`` (and any ``extra_columns``).
    description : str
    extra_columns : sequence of str
        Further columns to append after the three required ones.
    float_decimals : int, optional
        None (default): every value as Python ``repr``, which reads back bit-exactly.
        An int in [1, 15]: fixed point with that many decimals, formatted in compiled code
        (about 50x faster; values read back within half a unit of the last decimal; times
        ``i / rate`` read back exactly).  The synthesizer uses 12 (1e-12 rad vs a 1.6e-4 rad count).

    Returns
    -------
    Path
        The directory.  The result is validated by reading it back (metadata only).

    Raises
    ------
    RunsetError
        Inconsistent input (missing key, arrays of different length, non-finite).
    """
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    index = out / INDEX_NAME
    entries = []
    for i, (meta, arrays) in enumerate(runs):
        m = meta.meta() if isinstance(meta, Run) else dict(meta)
        m.setdefault("file", f"{m.get('id', f'run{i}')}.csv")
        for key in RUN_KEYS:
            if key not in m:
                raise RunsetError(index, f"runs[{i}].{key}", None, "missing key")
        cols = _arrays_of(arrays)
        names = list(CSV_COLUMNS) + list(extra_columns)
        columns = []
        n = None
        for name in names:
            if name not in cols:
                raise RunsetError(out / m["file"], name, None, "missing column")
            col = np.asarray(cols[name], dtype=np.float64)
            if col.ndim != 1 or (n is not None and col.shape[0] != n):
                raise RunsetError(out / m["file"], name, col.shape, "columns must be 1-d of equal length")
            if not np.all(np.isfinite(col)):
                raise RunsetError(out / m["file"], name, "non-finite", "must be finite")
            n = col.shape[0]
            columns.append((name, col))
        (out / m["file"]).parent.mkdir(parents=True, exist_ok=True)
        big = max((float(np.max(np.abs(c))) for _, c in columns if c.size), default=0.0)
        if float_decimals is not None and big < 1e15:
            if not (isinstance(float_decimals, int) and 1 <= float_decimals <= 15):
                raise RunsetError(index, "float_decimals", float_decimals, "expected an int in [1, 15] or None")
            header = (",".join(n for n, _ in columns) + "\n").encode()
            body = _format_fixed_body(np.vstack([c for _, c in columns]), float_decimals)
            (out / m["file"]).write_bytes(header + body)
        else:
            (out / m["file"]).write_text(_format_csv(columns), encoding="utf-8")
        entry = {k: (float(m[k]) if k not in ("id", "file") else m[k]) for k in RUN_KEYS}
        entry.update({k: v for k, v in m.items() if k not in RUN_KEYS})
        entries.append(entry)
    doc = {
        "format": FORMAT,
        "description": description,
        "rig": dataclasses.asdict(rig),
        "runs": entries,
    }
    tmp = index.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(index)
    load_runset(out)
    return out
