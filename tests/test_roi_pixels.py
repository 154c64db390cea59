"""The pixels around tracked boxes that track keeps for identify (issue 13)."""

import numpy as np

from sweeploc_cli.models.roi_pixels import RoiPixels


def test_kept_pixels_serve_the_regions_they_hold_and_only_those():
    image = np.arange(100 * 200 * 3, dtype=np.uint32).reshape(100, 200, 3).astype(np.uint8)
    pixels = RoiPixels()
    pixels.keep(7, image, [[50, 40, 20, 10]])  # grown by 0.5 x size + 8 px per side
    assert len(pixels) == 1
    (x0, y0), kept = pixels.region(7, [[45, 35, 75, 55]], (200, 100))
    assert (x0, y0) == (32, 27) and kept.shape == (36, 56, 3)  # x 32..88, y 27..63
    np.testing.assert_array_equal(kept, image[27:63, 32:88])
    assert pixels.region(7, [[20, 35, 75, 55]], (200, 100)) is None  # reaches beyond them
    assert pixels.region(8, [[50, 40, 60, 45]], (200, 100)) is None  # another frame


def test_regions_past_the_frame_edge_are_held_by_pixels_that_reach_it():
    image = np.zeros((100, 200, 3), np.uint8)
    pixels = RoiPixels()
    pixels.keep(0, image, [[190, 90, 10, 10]])  # at the bottom-right corner
    assert pixels.region(0, [[180, 80, 230, 140]], (200, 100)) is not None
    pixels.keep(1, image, [])  # no box: nothing kept
    assert len(pixels) == 1


def test_boards_far_apart_keep_two_small_regions_and_overlapping_ones_one():
    image = np.zeros((100, 400, 3), np.uint8)
    pixels = RoiPixels()
    pixels.keep(0, image, [[20, 40, 20, 10], [340, 40, 20, 10]])  # far apart
    (left, _), a = pixels.region(0, [[20, 40, 40, 50]], (400, 100))
    (right, _), b = pixels.region(0, [[340, 40, 360, 50]], (400, 100))
    assert left == 2 and right == 322 and a.shape[1] + b.shape[1] < 120  # not the whole width
    assert pixels.region(0, [[20, 40, 40, 50], [340, 40, 360, 50]], (400, 100)) is None
    pixels.keep(1, image, [[20, 40, 20, 10], [45, 40, 20, 10]])  # their margins overlap
    (origin, joined) = pixels.region(1, [[20, 40, 65, 50]], (400, 100))
    assert origin == (2, 27) and joined.shape[1] == 83 - 2
