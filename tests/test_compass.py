import math

import numpy as np
import pytest
from helpers import TINY_SITE
from scipy.spatial.transform import Rotation

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.compass import (
    BUILTIN_FORMATS,
    DEFAULT_SMOOTH_S,
    CompassFormat,
    CompassTrack,
    float_columns,
    format_for,
    has_columns,
    read_compass,
)

EPOCH_NS = 1_718_030_736_872_695_300  # a Sensor Logger `time` value: Unix nanoseconds


def wrap180(deg):
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def write(tmp_path, text, name="compass.csv", encoding="utf-8"):
    path = tmp_path / name
    path.write_text(text, encoding=encoding)
    return path


def write_rows(tmp_path, header, rows, name="compass.csv"):
    lines = [",".join(header)] + [",".join(str(v) for v in row) for row in rows]
    return write(tmp_path, "\n".join(lines) + "\n", name)


def log_times(duration_s=2.0, rate_hz=50.0, seed=0):
    """Irregular sampling instants like a phone's (and the simulator's): 2 ms jitter."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz) + 1
    t = np.arange(n) / rate_hz + rng.normal(0, 0.002, n)
    t[0] = 0.0
    return np.sort(np.clip(t, 0, duration_s))


def upright_phone_rotation(heading_deg, elevation_deg=5.0):
    """Device -> world (east, north, up) rotation of a portrait phone filming at a heading."""
    h, e = np.radians(heading_deg), np.radians(elevation_deg)
    forward = np.stack([np.sin(h), np.cos(h), np.zeros_like(h)], -1)
    right = np.stack([np.cos(h), -np.sin(h), np.zeros_like(h)], -1)
    up = np.broadcast_to([0.0, 0.0, 1.0], forward.shape)
    camera = np.cos(e)[..., None] * forward + np.sin(e)[..., None] * up  # along device -z
    top = -np.sin(e)[..., None] * forward + np.cos(e)[..., None] * up  # device y
    return Rotation.from_matrix(np.stack([right, top, -camera], axis=-1))  # columns x, y, z


def orientation_rows(t, rotation, mirror_yaw=False):
    """Sensor Logger Orientation.csv rows; roll, pitch, yaw as Android's getOrientation."""
    m = rotation.as_matrix()
    yaw = np.arctan2(m[:, 0, 1], m[:, 1, 1])
    pitch = np.arcsin(-m[:, 2, 1])
    roll = np.arctan2(-m[:, 2, 0], m[:, 2, 2])
    if mirror_yaw:
        yaw = -yaw
    q = rotation.as_quat()  # x, y, z, w
    return [
        (EPOCH_NS + int(ti * 1e9), f"{ti:.6f}", q[i, 2], q[i, 1], q[i, 0], q[i, 3], roll[i],
         pitch[i], yaw[i])
        for i, ti in enumerate(t)
    ]  # fmt: skip


ORIENTATION_HEADER = ["time", "seconds_elapsed", "qz", "qy", "qx", "qw", "roll", "pitch", "yaw"]


# --- formats ------------------------------------------------------------------------------


def test_simple_format(tmp_path):
    path = write(tmp_path, "t_s,heading_deg\n0.0000,20.167\n0.0202,15.312\n0.0424,19.196\n")
    track = read_compass(path)
    assert track.format_name == "simple"
    np.testing.assert_allclose(track.t_s, [0.0, 0.0202, 0.0424])
    np.testing.assert_allclose(track.heading_deg, [20.167, 15.312, 19.196])
    assert track.source == path


def test_header_detection_tolerates_bom_spaces_case_and_order(tmp_path):
    text = "\ufeff Heading_Deg , T_S \n10.0, 0.0\n20.0, 1.0\n"
    track = read_compass(write(tmp_path, text))
    assert track.format_name == "simple"
    np.testing.assert_allclose(track.heading_at([0.5], smooth_s=0), [15.0])


def test_sensorlogger_compass(tmp_path):
    t = log_times(2.0, rate_hz=100.0)
    bearing = (350.0 + 40.0 * t) % 360.0  # crosses north
    rows = [(EPOCH_NS + int(ti * 1e9), f"{ti:.6f}", f"{bearing[i]:.4f}") for i, ti in enumerate(t)]
    path = write_rows(tmp_path, ["time", "seconds_elapsed", "magneticBearing"], rows, "Compass.csv")
    track = read_compass(path)
    assert track.format_name == "sensorlogger-compass"
    np.testing.assert_allclose(track.t_s, t, atol=1e-6)  # seconds_elapsed, not the ns clock
    np.testing.assert_allclose(track.heading_deg, 350.0 + 40.0 * t, atol=1e-3)  # unwrapped
    assert track.direction() == "cw"


def test_sensorlogger_orientation_gives_camera_heading_of_upright_phone(tmp_path):
    t = log_times(2.0, rate_hz=100.0)
    heading = 300.0 + 60.0 * t  # crosses north: 300 -> 420
    elevation = 5.0 + 3.0 * np.sin(3 * t)  # aiming a little up, as at signboards
    rows = orientation_rows(t, upright_phone_rotation(heading, elevation))
    track = read_compass(write_rows(tmp_path, ORIENTATION_HEADER, rows, "Orientation.csv"))
    assert track.format_name == "sensorlogger-orientation"
    np.testing.assert_allclose(wrap180(track.heading_deg - heading), 0, atol=1e-4)
    assert track.direction() == "cw"


def test_sensorlogger_orientation_of_flat_phone_uses_top_edge(tmp_path):
    # Lying face up: the camera sees the floor, so the heading is where the top edge points,
    # which is Android's yaw (east = +pi/2).
    t = np.linspace(0, 1, 11)
    heading = 80.0 - 30.0 * t
    rotation = Rotation.from_euler("z", -heading[:, None], degrees=True)  # z up: turns ccw
    rows = orientation_rows(t, rotation)
    track = read_compass(write_rows(tmp_path, ORIENTATION_HEADER, rows))
    np.testing.assert_allclose(track.heading_deg, heading, atol=1e-4)
    np.testing.assert_allclose([float(r[-1]) for r in rows], np.radians(heading), atol=1e-9)
    assert track.direction() == "ccw"


def test_sensorlogger_orientation_in_ios_frame_is_refused(tmp_path):
    # iOS without "Standardise Units & Frames": yaw turns the other way; reading it as Android
    # would mirror the sweep, so a file whose yaw and quaternion disagree is refused.
    t = np.linspace(0, 1, 11)
    rotation = Rotation.from_euler("z", -(40.0 + 50.0 * t)[:, None], degrees=True)
    rows = orientation_rows(t, rotation, mirror_yaw=True)
    with pytest.raises(InputError, match="Standardise Units & Frames"):
        read_compass(write_rows(tmp_path, ORIENTATION_HEADER, rows))


def test_format_for_and_builtin_names():
    assert [f.name for f in BUILTIN_FORMATS] == [
        "simple",
        "sensorlogger-compass",
        "sensorlogger-orientation",
    ]
    assert format_for(["seconds_elapsed", "time", "magneticBearing"], BUILTIN_FORMATS).name == (
        "sensorlogger-compass"
    )
    assert format_for(ORIENTATION_HEADER, BUILTIN_FORMATS).name == "sensorlogger-orientation"
    assert format_for(["x", "y"], BUILTIN_FORMATS) is None


def test_plugin_registers_builtins_and_a_throwaway_format(tmp_path):
    import sweeploc_plugins.compass_formats as builtin
    from sweeploc_cli.core.hookspecs import hookimpl
    from sweeploc_cli.core.registry import compass_formats, new_plugin_manager

    def parse_ms(header, rows):
        t_ms, heading = float_columns(header, rows, "ms", "deg")
        return t_ms / 1000.0, heading

    millis = CompassFormat("millis", "milliseconds", has_columns("ms", "deg"), parse_ms, ("ms",))

    class ThrowawayPlugin:
        @hookimpl
        def sweeploc_register_compass_formats(self, register):
            register(millis)

    pm = new_plugin_manager(load_entry_points=False)
    pm.register(builtin)
    pm.register(ThrowawayPlugin())
    formats = compass_formats(pm)
    # built-ins first (their order does not matter: their headers never overlap)
    assert {f.name for f in formats[:3]} == {f.name for f in BUILTIN_FORMATS}
    assert formats[3] is millis
    track = read_compass(write(tmp_path, "ms,deg\n0,10\n500,20\n1000,30\n"), formats)
    assert track.format_name == "millis"
    assert track.coverage() == (0.0, 1.0)


# --- interpolation and smoothing ---------------------------------------------------------


def test_interpolation_across_north():
    track = CompassTrack([0.0, 1.0, 2.0], [350.0, 10.0, 30.0])
    np.testing.assert_allclose(track.heading_at([0.5, 1.5], smooth_s=0), [0.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(track.heading_at(0.25, smooth_s=0), 355.0)
    ccw = CompassTrack([0.0, 1.0], [10.0, 350.0])
    np.testing.assert_allclose(ccw.heading_at(0.75, smooth_s=0), 355.0)
    assert ccw.direction() == "ccw"


def test_heading_at_range_shape_and_ends():
    t = log_times(2.0)
    track = CompassTrack(t, (-5.0 + 20.0 * t) % 360.0)  # starts at 355, ends at 35
    out = track.heading_at(np.linspace(-1, 3, 41).reshape(41, 1))
    assert out.shape == (41, 1)
    assert np.all((out >= 0) & (out < 360))
    # outside the log the heading is held at its ends
    np.testing.assert_allclose(wrap180(out[:5, 0] - 355.0), 0, atol=1e-6)
    np.testing.assert_allclose(out[-5:, 0], 35.0, atol=1e-6)


def test_smoothing_is_exact_at_constant_turn_rate():
    t = log_times(3.0, seed=1)
    track = CompassTrack(t, (100.0 - 45.0 * t) % 360.0)
    frames = np.arange(90) / 30.0
    for smooth_s in (0.05, DEFAULT_SMOOTH_S, 0.5):
        got = track.heading_at(frames, smooth_s=smooth_s)
        np.testing.assert_allclose(wrap180(got - (100.0 - 45.0 * frames)), 0, atol=1e-6)


def test_smoothing_reduces_white_noise_without_bias():
    # 20 sweeps at a constant 50 deg/s through north, 3 deg white noise on a 50 Hz compass
    rng = np.random.default_rng(7)
    frames = np.arange(210) / 30.0
    raw, smooth = [], []
    for seed in range(20):
        t = log_times(7.1, seed=seed)
        track = CompassTrack(t, (200.0 + 50.0 * t + rng.normal(0, 3.0, len(t))) % 360.0)
        raw.append(wrap180(track.heading_at(frames, smooth_s=0) - (200.0 + 50.0 * frames)))
        smooth.append(wrap180(track.heading_at(frames) - (200.0 + 50.0 * frames)))
    raw, smooth = np.concatenate(raw), np.concatenate(smooth)
    assert np.sqrt(np.mean(raw**2)) > 2.0
    assert np.sqrt(np.mean(smooth**2)) < 0.4 * np.sqrt(np.mean(raw**2))
    assert abs(smooth.mean()) < 0.1


def test_smoothing_is_vectorised_over_many_times():
    t = log_times(8.0, rate_hz=100.0)
    track = CompassTrack(t, 30.0 * t)
    frames = np.linspace(t[0], t[-1], 20_000)
    np.testing.assert_allclose(wrap180(track.heading_at(frames) - 30.0 * frames), 0, atol=1e-6)


def test_sparse_log_falls_back_to_interpolation():
    track = CompassTrack([0.0, 1.0, 2.0], [0.0, 10.0, 40.0])  # no window holds 3 readings
    np.testing.assert_allclose(track.heading_at([0.5, 1.5]), [5.0, 25.0])


def test_turn_rate_follows_a_hand_sweep_through_north():
    # 0 -> 360 deg in 7 s, fastest (80 deg/s) in the middle, counter-clockwise, 3 deg noise
    rng = np.random.default_rng(3)
    t = log_times(7.0, seed=3)
    turned = -180.0 * (1 - np.cos(np.pi * t / 7.0))
    track = CompassTrack(t, (turned + rng.normal(0, 3.0, len(t))) % 360.0)
    times = np.linspace(0.5, 6.5, 61)
    truth = -180.0 * np.pi / 7.0 * np.sin(np.pi * times / 7.0)
    got = track.turn_rate_at(times)
    assert np.sqrt(np.mean((got - truth) ** 2)) < 6.0
    assert track.turn_rate_at(np.array([[-1.0, 9.0]])).tolist() == [[0.0, 0.0]]  # held there


def test_turn_rate_of_a_sparse_log_is_the_readings_slope():
    track = CompassTrack([0.0, 1.0, 2.0], [0.0, 10.0, 40.0])  # no window holds 3 readings
    np.testing.assert_allclose(track.turn_rate_at([0.5, 1.5, 2.0]), [10.0, 30.0, 30.0])


def test_direction_over_part_of_the_log():
    t = np.linspace(0, 4, 201)
    # turn right for 2 s, then left
    track = CompassTrack(t, np.where(t < 2, 40.0 * t, 160.0 - 40.0 * t))
    assert track.direction() == "cw"
    assert track.direction(2.2, 4.0) == "ccw"
    assert track.direction(0.5, 1.5) == "cw"
    assert track.direction(1.01, 1.02) == "cw"  # no reading inside: from the interpolated ends


# --- alignment, coverage, digest ---------------------------------------------------------


def test_offset_is_added_to_compass_times(tmp_path):
    path = write(tmp_path, "t_s,heading_deg\n2.0,10\n3.0,20\n12.0,110\n")
    track = read_compass(path, offset_s=-2.0)  # the log started 2 s before the video
    assert track.coverage() == (0.0, 10.0)
    assert track.offset_s == -2.0
    np.testing.assert_allclose(track.heading_at(0.5, smooth_s=0), 15.0)
    assert read_compass(path, offset_s=1.0).coverage() == (3.0, 13.0)  # started 1 s after
    with pytest.raises(InputError, match="no compass-log formats"):
        read_compass(path, formats=[])
    with pytest.raises(InputError, match="offset"):
        read_compass(path, offset_s=math.nan)


def test_check_covers(tmp_path):
    rows = "".join(f"{t / 10:.1f},{t}\n" for t in range(5, 33))  # 10 Hz, 0.5-3.2 s
    track = read_compass(write(tmp_path, "t_s,heading_deg\n" + rows))
    with pytest.raises(InputError) as err:
        track.check_covers(0.0, 6.0)
    assert "covers 0.50-3.20 s but the video runs 0.00-6.00 s" in str(err.value)
    assert "compass.csv" in str(err.value)
    track.check_covers(0.5, 3.2)
    track.check_covers(0.47, 3.23)  # within the default tolerance
    track.check_covers(0.0, 3.2, tolerance_s=0.5)
    with pytest.raises(InputError):
        track.check_covers(0.6, 3.3)


def test_readings_too_far_apart_for_a_sweep_are_refused(tmp_path):
    """Issue 12, finding 13: milliseconds under a seconds header (readings "20 s" apart)
    used to give a confident fix from a heading interpolated over seconds."""
    rows = "".join(f"{t},{t / 100:.2f}\n" for t in range(0, 8001, 20))  # ms, 50 Hz
    track = read_compass(write(tmp_path, "t_s,heading_deg\n" + rows))
    with pytest.raises(InputError) as err:
        track.check_covers(0.0, 6.0)
    message = str(err.value)
    assert "no reading from 0.00 to 20.00 s" in message and "0.5 s apart" in message
    # A gap within the video is refused; gaps before or after it do not matter.
    times = [0.0, 0.3, 0.6, 0.9, 1.5, 1.8, 2.1, 2.4, 5.0]
    track = CompassTrack(times, np.arange(len(times)) * 10.0)
    track.check_covers(0.3, 0.9)
    track.check_covers(1.5, 2.4)
    track.check_covers(1.6, 2.3)
    with pytest.raises(InputError, match="from 0.90 to 1.50 s"):
        track.check_covers(0.0, 2.4)
    with pytest.raises(InputError, match="from 2.40 to 5.00 s"):
        track.check_covers(2.0, 5.0)


def test_digest_follows_content():
    track = CompassTrack([0.0, 1.0], [10.0, 20.0])
    same = CompassTrack([0.0, 1.0], [10.0, 20.0], source="elsewhere.csv")
    assert track.digest() == same.digest()
    assert len(track.digest()) == 64
    assert CompassTrack([0.0, 1.0], [10.0, 21.0]).digest() != track.digest()
    assert CompassTrack([0.1, 1.1], [10.0, 20.0]).digest() != track.digest()


# --- bad input ---------------------------------------------------------------------------

BAD_INPUTS = {
    "empty": ("", "is empty"),
    "blank": ("\n\n", "is empty"),
    "header only": ("t_s,heading_deg\n", "header but no readings"),
    "one reading": ("t_s,heading_deg\n0,10\n", "only 1 reading"),
    "unknown header": ("time,angle\n0,1\n1,2\n", "unknown header 'time,angle'"),
    "not a number": ("t_s,heading_deg\n0,10\n1,20\n2,abc\n", "row 4: heading_deg 'abc' is not a"),
    "nan": ("t_s,heading_deg\n0,10\nnan,20\n", "row 3: t_s is 'nan'"),
    "inf": ("t_s,heading_deg\n0,10\n1,inf\n", "row 3: heading_deg is 'inf'"),
    "out of order": ("t_s,heading_deg\n0,10\n2,20\n1,30\n", "row 4: timestamp 1.0000 s is out of"),
    "duplicated": ("t_s,heading_deg\n0,10\n1,20\n1,30\n", "row 4: timestamp 1.0000 s is dupl"),
    "radians": ("t_s,heading_deg\n0,0.1\n1,1.2\n2,2.5\n", "looks like radians; convert to deg"),
    "short row": ("t_s,heading_deg\n0,10\n1\n", "row 3: 1 value but the header has 2"),
    "blank lines keep row numbers": ("t_s,heading_deg\n\n0,10\n\n1,x\n", "row 5: heading_deg 'x'"),
}


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_gives_one_clear_line(tmp_path, case):
    text, expected = BAD_INPUTS[case]
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        read_compass(path)
    message = str(err.value)
    assert expected in message
    assert str(path) in message
    assert "\n" not in message


def test_unknown_header_lists_the_known_formats(tmp_path):
    with pytest.raises(InputError) as err:
        read_compass(write(tmp_path, "time,angle\n0,1\n1,2\n"))
    message = str(err.value)
    for fmt in BUILTIN_FORMATS:
        assert fmt.name in message
    assert "t_s, heading_deg" in message and "magneticBearing" in message and "qw" in message


def test_still_phone_near_north_is_not_taken_for_radians(tmp_path):
    track = read_compass(write(tmp_path, "t_s,heading_deg\n0,359.5\n1,0.4\n2,359.8\n"))
    assert track.direction() in ("cw", "ccw")
    assert read_compass(write(tmp_path, "t_s,heading_deg\n0,3.1\n1,3.15\n2,3.2\n"))


def test_missing_folder_and_binary_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_compass(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="is a folder"):
        read_compass(tmp_path)
    binary = tmp_path / "video.mp4"
    binary.write_bytes(b"\x00\x00\x00\x18ftypmp42\xff\xfe\x80\x81")
    with pytest.raises(InputError, match=r"video\.mp4"):
        read_compass(binary)


def test_bad_sensorlogger_value_names_the_row(tmp_path):
    header = ["time", "seconds_elapsed", "magneticBearing"]
    rows = [(EPOCH_NS, "0.0", "12.5"), (EPOCH_NS + 10**7, "0.01", ""), (EPOCH_NS, "0.02", "13")]
    with pytest.raises(InputError, match=r"Compass\.csv row 3: magneticBearing '' is not a number"):
        read_compass(write_rows(tmp_path, header, rows, "Compass.csv"))


# --- a real simulator log ----------------------------------------------------------------


def test_simulated_log_matches_truth_within_compass_error(tmp_path):
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.clip import SimParams, simulate_clip

    params = SimParams(seed=1, size=(80, 60), duration_s=1.5, sweep_deg=90, pedestrians=0)
    truth = simulate_clip(load_site(TINY_SITE), params, tmp_path)
    track = read_compass(tmp_path / "compass.csv")
    assert track.format_name == "simple"
    assert len(track) == truth["compass"]["samples"]
    frames = truth["frames"]
    t = np.array([f["t_s"] for f in frames])
    track.check_covers(t[0], t[-1])
    assert track.direction() == truth["sweep"]["direction"]

    error = wrap180(track.heading_at(t) - np.array([f["heading_deg"] for f in frames]))
    raw = wrap180(track.heading_at(t, smooth_s=0) - np.array([f["heading_deg"] for f in frames]))
    stats = truth["compass"]
    assert abs(error.mean() - stats["mean_error_deg"]) < 1.5
    assert np.abs(error - stats["mean_error_deg"]).max() < 2.5 * stats["error_std_deg"]
    assert error.std() < raw.std()  # smoothing removes part of the white noise
