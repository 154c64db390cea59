"""Compass logs: read the CSV a phone (or the simulator) wrote, align it with the video clock,
and give the heading at any frame time.

The formats are documented in docs/compass.md. Formats are detected by header; plugins add
more through the `sweeploc_register_compass_formats` hook (see `CompassFormat`).
"""

from __future__ import annotations

import csv
import hashlib
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)

# Half-width of the local line fitted by `heading_at`. Measured on 60 simulated sweeps with a
# 50 Hz compass and 3 deg white noise (docs/compass.md#smoothing): the error at frame times
# drops from 2.5 deg RMS to 0.8, while the smoothing's own bias where the sweep speeds up or
# slows down stays at 0.16 deg RMS (0.8 max). Within 0.2 deg of the best window for 1-5 deg
# noise and 50-100 Hz; wider windows start to round off the turns.
DEFAULT_SMOOTH_S = 0.2
# The turn rate's window is wider: on a simulated 7 s turn with 3-degree readings at 50 Hz the
# slope from +-0.2 s is off by 9 deg/s RMS, from +-0.3 s by 4; a hand sweep's rate changes
# over about a second, so wider windows start to flatten it.
TURN_RATE_SMOOTH_S = 0.3
# How far the log may fall short of the video at either end before `check_covers` complains:
# about one compass interval plus a frame, the slack of a log and video started together.
DEFAULT_COVER_TOLERANCE_S = 0.05
# The largest gap between readings a sweep can rest on. Phones log the heading at 10-100 Hz
# (Sensor Logger up to 100, a browser's deviceorientation about 60, the simulator 50); over a
# gap the heading is interpolated, and a hand sweep (about 45 deg/s, speeding up and slowing
# down) turns some 20 deg in 0.5 s. Wider gaps mean a broken log, such as milliseconds
# written under a seconds header (readings "20 s" apart).
MAX_READING_GAP_S = 0.5
# Sensor Logger's Orientation.csv is about 17 kB per second at 100 Hz: 16 MB is a quarter of
# an hour. The rows are held as text while parsed: 64 MB took 0.95 GB (worst_inputs.py).
MAX_COMPASS_BYTES = 16 * 2**20
# No log value is bigger (epoch nanoseconds are about 1.8e18); near 1e308, differences and
# squares overflow numpy.
MAX_COMPASS_VALUE = 1e19
# A camera axis this close to vertical has no useful horizontal direction (orientation format).
_MIN_HORIZONTAL = math.sin(math.radians(10.0))


class CompassValueError(ValueError):
    """A bad value in data row `index` (0-based, header excluded); the reader adds the row."""

    def __init__(self, index: int, message: str):
        super().__init__(message)
        self.index = index


@dataclass(frozen=True)
class CompassFormat:
    """One compass-log CSV format.

    `matches(header)` and `parse(header, rows)` receive the header's column names normalised:
    whitespace and a byte-order mark stripped, lower case. `parse` returns (t_s, heading_deg)
    with exactly one reading per row, in file order; it raises `CompassValueError` for a bad
    value (with the row's index) or `InputError` for anything else. Headings are degrees
    clockwise from north, wrapped or not; times are seconds on the log's own clock.
    """

    name: str
    description: str
    matches: Callable[[list[str]], bool]
    parse: Callable[[list[str], list[list[str]]], tuple[np.ndarray, np.ndarray]]
    columns: tuple[str, ...] = ()  # the columns it needs, as printed in messages and docs


def normalise_header(names: Sequence[str]) -> list[str]:
    return [name.replace("\ufeff", "").strip().lower() for name in names]


def has_columns(*required: str) -> Callable[[list[str]], bool]:
    """A `matches` function: the header holds all `required` columns (any order, extras ok)."""
    wanted = set(normalise_header(required))
    return lambda header: wanted <= set(normalise_header(header))


def float_columns(header: list[str], rows: list[list[str]], *names: str) -> list[np.ndarray]:
    """The named columns as finite float arrays; raises CompassValueError on the first bad one."""
    positions = [header.index(name) for name in normalise_header(names)]
    out = np.empty((len(names), len(rows)))
    for i, row in enumerate(rows):
        for k, (name, pos) in enumerate(zip(names, positions, strict=True)):
            text = row[pos].strip()
            try:
                value = float(text)
            except ValueError:
                raise CompassValueError(i, f"{name} {text!r} is not a number") from None
            if not math.isfinite(value):
                raise CompassValueError(i, f"{name} is {text!r}, not a finite number")
            if abs(value) > MAX_COMPASS_VALUE:
                raise CompassValueError(i, f"{name} {text!r} is beyond +-{MAX_COMPASS_VALUE:g}")
            out[k, i] = value
    return list(out)


# --- the built-in formats ------------------------------------------------------------------


def _parse_simple(header, rows):
    return tuple(float_columns(header, rows, "t_s", "heading_deg"))


def _parse_sensorlogger_compass(header, rows):
    return tuple(float_columns(header, rows, "seconds_elapsed", "magneticBearing"))


def _parse_sensorlogger_orientation(header, rows):
    t, qx, qy, qz, qw, yaw = float_columns(
        header, rows, "seconds_elapsed", "qx", "qy", "qz", "qw", "yaw"
    )
    norm = np.sqrt(qx**2 + qy**2 + qz**2 + qw**2)
    if np.any(norm < 0.5):
        raise CompassValueError(int(np.argmax(norm < 0.5)), "the quaternion is not a rotation")
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    # Rotation matrix entries (device -> world, world = east, north, up: Android's rotation
    # vector). Column 1 is the device's top edge (y), column 2 its screen normal (z).
    r01, r11 = 2 * (qx * qy - qz * qw), 1 - 2 * (qx**2 + qz**2)
    r02, r12 = 2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw)
    _check_android_frame(yaw, r01, r11)
    # The rear camera looks along -z. When it points at the floor or ceiling, fall back to the
    # direction of the top edge, which is where a phone held flat is "facing".
    east, north = -r02, -r12
    flat = np.hypot(east, north) < _MIN_HORIZONTAL
    east, north = np.where(flat, r01, east), np.where(flat, r11, north)
    return t, np.degrees(np.arctan2(east, north))


def _check_android_frame(yaw, r01, r11):
    """Refuse a file whose yaw is not Android's azimuth of the top edge (clockwise from north).

    Sensor Logger writes that convention on Android, and on iOS with "Standardise Units &
    Frames"; without it iOS yaw turns the other way, and reading it as Android would mirror
    the sweep. Only rows whose top edge is well off vertical can tell the two apart.
    """
    usable = np.hypot(r01, r11) > 0.5
    if np.count_nonzero(usable) < 5:
        log.debug("orientation log: too few tilted rows to check the yaw convention")
        return
    azimuth = np.arctan2(r01, r11)[usable]
    diff = np.degrees(np.angle(np.exp(1j * (yaw[usable] - azimuth))))
    median = float(np.median(np.abs(diff)))
    if median > 5.0:
        raise InputError(
            f"yaw disagrees with the quaternion by {median:.0f} deg (median), so it is not in "
            "Android's frame; record with Sensor Logger's 'Standardise Units & Frames' on, "
            "or use its Compass.csv"
        )


SIMPLE = CompassFormat(
    name="simple",
    description="SweepLoc's own log (what `sweeploc simulate` writes): seconds, degrees",
    matches=has_columns("t_s", "heading_deg"),
    parse=_parse_simple,
    columns=("t_s", "heading_deg"),
)
SENSORLOGGER_COMPASS = CompassFormat(
    name="sensorlogger-compass",
    description="Sensor Logger's Compass.csv: magnetic bearing in degrees",
    matches=has_columns("seconds_elapsed", "magneticBearing"),
    parse=_parse_sensorlogger_compass,
    columns=("time", "seconds_elapsed", "magneticBearing"),
)
SENSORLOGGER_ORIENTATION = CompassFormat(
    name="sensorlogger-orientation",
    description="Sensor Logger's Orientation.csv: heading of the rear camera from the quaternion",
    matches=has_columns("seconds_elapsed", "qx", "qy", "qz", "qw", "yaw"),
    parse=_parse_sensorlogger_orientation,
    columns=("time", "seconds_elapsed", "qz", "qy", "qx", "qw", "roll", "pitch", "yaw"),
)
BUILTIN_FORMATS: tuple[CompassFormat, ...] = (
    SIMPLE,
    SENSORLOGGER_COMPASS,
    SENSORLOGGER_ORIENTATION,
)


def format_for(header: Sequence[str], formats: Sequence[CompassFormat]) -> CompassFormat | None:
    """The first format whose `matches` accepts the header, or None."""
    names = normalise_header(header)
    return next((fmt for fmt in formats if fmt.matches(names)), None)


def describe_formats(formats: Sequence[CompassFormat]) -> str:
    return "; ".join(f"{fmt.name} ({', '.join(fmt.columns) or '?'})" for fmt in formats)


# --- reading -------------------------------------------------------------------------------


def read_compass(
    path, formats: Sequence[CompassFormat] = BUILTIN_FORMATS, offset_s: float = 0.0
) -> CompassTrack:
    """Read a compass log and put it on the video clock: video time = log time + offset_s.

    `offset_s` is added to every compass time: a positive offset means the compass log started
    offset_s seconds after the video (its first reading belongs at video time offset_s); a log
    started before the video needs a negative one. Every problem raises a one-line InputError
    naming the file and, where it applies, the row (file line, header = row 1).
    """
    path = Path(path)
    where = f"compass log {path}"
    if not math.isfinite(offset_s):
        raise InputError(f"compass offset {offset_s!r} is not a finite number of seconds")
    if not formats:
        raise InputError(f"{where}: no compass-log formats are registered (reinstall sweeploc)")
    header, rows, line_numbers = _read_csv(path, where)
    fmt = format_for(header, formats)
    if fmt is None:
        raise InputError(
            f"{where}: unknown header {','.join(header)!r}; "
            f"known formats: {describe_formats(formats)}"
        )
    names = normalise_header(header)
    for row, line in zip(rows, line_numbers, strict=True):
        if len(row) != len(names):
            values = f"{len(row)} value" + ("s" if len(row) != 1 else "")
            raise InputError(
                f"{where} row {line}: {values} but the header has {len(names)} columns"
            )
    try:
        t_s, heading = fmt.parse(names, rows)
    except CompassValueError as exc:
        raise InputError(f"{where} row {line_numbers[exc.index]}: {exc}") from None
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    t_s, heading = np.asarray(t_s, float), np.asarray(heading, float)
    if t_s.shape != heading.shape or t_s.shape != (len(rows),):
        raise InputError(
            f"{where}: format {fmt.name} returned {t_s.shape} times for {len(rows)} rows"
        )
    _check_times(t_s, line_numbers, where)
    _check_degrees(heading, where)
    if np.any(np.diff(t_s + offset_s) <= 0):  # e.g. 1e-15 s apart, then offset by 100 s
        raise InputError(
            f"{where}: two readings are too close to tell apart once --compass-offset-s "
            f"{offset_s:g} is added"
        )
    log.debug("%s: %d readings, format %s", where, len(t_s), fmt.name)
    return CompassTrack(
        t_s + offset_s, heading, source=path, format_name=fmt.name, offset_s=offset_s
    )


def _read_csv(path: Path, where: str) -> tuple[list[str], list[list[str]], list[int]]:
    """Header, non-blank data rows and their file line numbers."""
    if path.exists() and not path.is_dir() and not path.is_file():
        raise InputError(f"{where} is not a regular file")  # a FIFO or a device never ends
    if path.is_file() and path.stat().st_size > MAX_COMPASS_BYTES:
        raise InputError(
            f"{where} is {path.stat().st_size / 2**20:.0f} MB; compass logs are read up to "
            f"{MAX_COMPASS_BYTES // 2**20} MB (a quarter of an hour at 100 Hz)"
        )
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows, lines = [], []
            for row in reader:
                if any(cell.strip() for cell in row):
                    rows.append(row)
                    lines.append(reader.line_num)
    except FileNotFoundError:
        raise InputError(f"{where} not found") from None
    except IsADirectoryError:
        raise InputError(f"{where} is a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise InputError(f"{where} is not a UTF-8 text CSV file") from None
    except csv.Error as exc:
        raise InputError(f"{where} is not valid CSV: {exc}") from None
    except OSError as exc:
        raise InputError(f"{where} cannot be read: {exc.strerror or exc}") from None
    if header is None or not any(cell.strip() for cell in header):
        raise InputError(f"{where} is empty")
    if not rows:
        raise InputError(f"{where} has a header but no readings")
    if len(rows) < 2:
        raise InputError(f"{where} has only 1 reading; need at least 2")
    return header, rows, lines


def _check_times(t_s: np.ndarray, line_numbers: list[int], where: str) -> None:
    steps = np.diff(t_s)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        row, before = line_numbers[i], line_numbers[i - 1]
        what = "duplicated" if steps[i - 1] == 0 else "out of order"
        raise InputError(
            f"{where} row {row}: timestamp {t_s[i]:.4f} s is {what} "
            f"(row {before} has {t_s[i - 1]:.4f} s); times must increase"
        )


def _check_degrees(heading: np.ndarray, where: str) -> None:
    # A sweep in radians stays within +-2 pi while still turning; in degrees it cannot.
    if np.all(np.abs(heading) <= 2 * math.pi) and np.ptp(heading) > 0.2:
        raise InputError(
            f"{where}: every heading is within +-2 pi ({heading.min():.2f} to "
            f"{heading.max():.2f}): looks like radians; convert to degrees"
        )


# --- the track -----------------------------------------------------------------------------


class CompassTrack:
    """Compass readings on the video clock: sorted `t_s`, unwrapped `heading_deg`."""

    def __init__(self, t_s, heading_deg, source=None, format_name="", offset_s=0.0):
        t_s = np.asarray(t_s, float)
        heading = np.asarray(heading_deg, float)
        if t_s.ndim != 1 or t_s.shape != heading.shape or len(t_s) < 2:
            raise ValueError("a compass track needs at least 2 times and as many headings")
        if not (np.all(np.isfinite(t_s)) and np.all(np.isfinite(heading))):
            raise ValueError("compass times and headings must be finite")
        if np.any(np.diff(t_s) <= 0):
            raise ValueError("compass times must increase")
        self.t_s = t_s
        self.heading_deg = np.unwrap(heading, period=360.0)
        self.source = Path(source) if source is not None else None
        self.format_name = format_name
        self.offset_s = float(offset_s)
        self.map_correction_deg = 0.0  # added to the log's (magnetic) headings, see turned()

    def __len__(self) -> int:
        return len(self.t_s)

    def turned(self, degrees: float) -> CompassTrack:
        """The same readings with `degrees` added: magnetic headings made map bearings."""
        track = CompassTrack(self.t_s, self.heading_deg + degrees, self.source,
                             self.format_name, self.offset_s)  # fmt: skip
        track.map_correction_deg = float(degrees)
        return track

    def __repr__(self) -> str:
        t0, t1 = self.coverage()
        return f"CompassTrack({self.name}, {len(self)} readings, {t0:.2f}-{t1:.2f} s)"

    @property
    def name(self) -> str:
        return str(self.source) if self.source is not None else "(in memory)"

    def coverage(self) -> tuple[float, float]:
        return float(self.t_s[0]), float(self.t_s[-1])

    def check_covers(
        self,
        t_start: float,
        t_end: float,
        tolerance_s: float = DEFAULT_COVER_TOLERANCE_S,
        hint: str = "align them with --compass-offset-s",
    ) -> None:
        """Raise InputError unless the log spans [t_start, t_end] (video times) within
        tolerance, with readings at most MAX_READING_GAP_S apart over that span. hint: what
        the message suggests when it does not (a recording's logs are aligned already)."""
        t0, t1 = self.coverage()
        if t0 > t_start + tolerance_s or t1 < t_end - tolerance_s:
            raise InputError(
                f"compass log {self.name} covers {t0:.2f}-{t1:.2f} s but the video runs "
                f"{t_start:.2f}-{t_end:.2f} s ({hint})"
            )
        # The readings that bracket the video: the last at or before its start to the first
        # at or after its end.
        first = max(int(np.searchsorted(self.t_s, t_start, side="right")) - 1, 0)
        last = min(int(np.searchsorted(self.t_s, t_end, side="left")), len(self.t_s) - 1)
        gaps = np.diff(self.t_s[first : last + 1])
        if gaps.size and gaps.max() > MAX_READING_GAP_S:
            at = first + int(gaps.argmax())
            raise InputError(
                f"compass log {self.name} has no reading from {self.t_s[at]:.2f} to "
                f"{self.t_s[at + 1]:.2f} s of the video ({gaps.max():.2f} s); a sweep needs "
                f"readings at most {MAX_READING_GAP_S:g} s apart (times in milliseconds "
                "under a seconds header?)"
            )

    def heading_at(self, t, smooth_s: float = DEFAULT_SMOOTH_S) -> np.ndarray:
        """Heading (deg in [0, 360)) at times `t`, held at the ends outside the log.

        With `smooth_s` > 0, the value of a line fitted to the unwrapped readings within
        +-smooth_s (tricube weights): white noise averages out, and a steady turn is not
        biased. Where the window holds fewer than 3 readings it falls back to interpolation.
        """
        t = np.clip(np.asarray(t, float), self.t_s[0], self.t_s[-1])
        flat = t.reshape(-1)
        value = np.interp(flat, self.t_s, self.heading_deg)
        if smooth_s > 0 and flat.size:
            value = value + self._local_line(flat, value, smooth_s)[0]
        out = np.mod(value, 360.0)
        out[out >= 360.0] = 0.0  # np.mod of a tiny negative number rounds to 360
        return out.reshape(t.shape)

    def turn_rate_at(self, t, smooth_s: float = TURN_RATE_SMOOTH_S) -> np.ndarray:
        """Turn rate (deg/s, + clockwise) at times `t`: the slope of `heading_at`'s local line,
        or of the readings either side where the window holds fewer than 3; 0 outside the log
        (the heading is held there)."""
        t = np.asarray(t, float)
        flat = t.reshape(-1)
        inside = (flat >= self.t_s[0]) & (flat <= self.t_s[-1])
        clipped = np.clip(flat, self.t_s[0], self.t_s[-1])
        right = np.clip(np.searchsorted(self.t_s, clipped, side="right"), 1, len(self.t_s) - 1)
        rate = np.diff(self.heading_deg)[right - 1] / np.diff(self.t_s)[right - 1]
        if smooth_s > 0 and flat.size:
            value = np.interp(clipped, self.t_s, self.heading_deg)
            _, slope, ok = self._local_line(clipped, value, smooth_s)
            rate = np.where(ok, slope, rate)
        return np.where(inside, rate, 0.0).reshape(t.shape)

    def _local_line(self, t, reference, smooth_s):
        """(correction to `reference`, slope, fitted) of a weighted local line fit around each
        of `t`; where fewer than 3 readings fall in the window, not fitted (0, 0)."""
        lo = np.searchsorted(self.t_s, t - smooth_s, side="left")
        hi = np.searchsorted(self.t_s, t + smooth_s, side="right")
        width = int((hi - lo).max())
        if width < 3:
            nothing = np.zeros_like(t)
            return nothing, nothing, np.zeros(t.shape, bool)
        # One padded row of window indices per query time: vectorised and memory ~ len(t) x width.
        idx = lo[:, None] + np.arange(width)[None, :]
        inside = idx < hi[:, None]
        idx = np.minimum(idx, len(self.t_s) - 1)
        dt = self.t_s[idx] - t[:, None]
        y = self.heading_deg[idx] - reference[:, None]  # centred: keeps precision
        w = np.where(inside, (1 - np.minimum(np.abs(dt) / smooth_s, 1.0) ** 3) ** 3, 0.0)
        s0, s1, s2 = w.sum(1), (w * dt).sum(1), (w * dt * dt).sum(1)
        sy, sty = (w * y).sum(1), (w * dt * y).sum(1)
        det = s0 * s2 - s1 * s1
        ok = (inside.sum(1) >= 3) & (det > 1e-9 * np.maximum(s0 * s0, 1e-300) * smooth_s**2)
        safe = np.where(ok, det, 1.0)
        intercept = np.where(ok, (s2 * sy - s1 * sty) / safe, 0.0)
        slope = np.where(ok, (s0 * sty - s1 * sy) / safe, 0.0)
        return intercept, slope, ok

    def direction(self, t0: float | None = None, t1: float | None = None) -> str:
        """'cw' if the heading trends up over [t0, t1], else 'ccw'."""
        lo = self.t_s[0] if t0 is None else t0
        hi = self.t_s[-1] if t1 is None else t1
        keep = (self.t_s >= lo) & (self.t_s <= hi)
        if np.count_nonzero(keep) >= 2:
            slope = np.polyfit(self.t_s[keep], self.heading_deg[keep], 1)[0]
        else:
            ends = np.interp([lo, hi], self.t_s, self.heading_deg)
            slope = ends[1] - ends[0]
        return "cw" if slope >= 0 else "ccw"

    def digest(self) -> str:
        """SHA-256 (hex) of the readings on the video clock: a cache key for the compass input."""
        h = hashlib.sha256(b"sweeploc.compass-track\0")
        h.update(np.ascontiguousarray(self.t_s, "<f8").tobytes())
        h.update(np.ascontiguousarray(self.heading_deg, "<f8").tobytes())
        return h.hexdigest()
