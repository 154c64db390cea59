"""The query video as a frame source: container times, ordered partial reads, bad files."""

import json

import numpy as np
import pytest
from helpers import TINY_SITE

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import load_site
from sweeploc_cli.models.video_source import VideoSource
from sweeploc_cli.sim.clip import SimParams, simulate_clip


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    out = tmp_path_factory.mktemp("video")
    params = SimParams(at=(3.0, 5.0), seed=2, size=(96, 72), duration_s=1.0)
    simulate_clip(load_site(TINY_SITE), params, out)
    return out


def test_frame_times_come_from_the_container(clip):
    video = VideoSource(clip / "video.mp4")
    truth = json.loads((clip / "truth.json").read_text())
    expected = [f["t_s"] for f in truth["frames"]]
    assert video.info.frame_count == len(expected)
    assert np.allclose(video.frame_times(), expected, atol=1e-3)
    assert float(video.frame_time(len(expected))) == pytest.approx(1.0, abs=1e-3)


def test_frames_yields_only_the_asked_indices_in_order(clip):
    video = VideoSource(clip / "video.mp4")
    got = [(i, t, frame.shape) for i, t, frame in video.frames([20, 3, 7])]
    assert [g[0] for g in got] == [3, 7, 20]
    assert got[1][1] == pytest.approx(7 / 30, abs=1e-3)
    assert all(shape == (72, 96, 3) for *_, shape in got)
    assert video.digest() == VideoSource(clip / "video.mp4").digest()


def test_bad_video_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        VideoSource(tmp_path / "none.mp4")
    (tmp_path / "text.mp4").write_text("hello")
    with pytest.raises(InputError, match="cannot be read"):
        VideoSource(tmp_path / "text.mp4")
