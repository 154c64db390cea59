import numpy as np


def test_line_of_sight_is_blocked_by_an_obstacle(tiny_site):
    geo = tiny_site.geometry
    # The pillar occupies 5.5..6.5 x 4.5..5.5.
    assert not geo.line_of_sight([3, 5], [9, 5])
    assert geo.line_of_sight([3, 3], [9, 3])
    many = geo.line_of_sight(np.array([[3, 5], [3, 3]]), np.array([[9, 5], [9, 3]]))
    assert many.tolist() == [False, True]


def test_line_of_sight_must_stay_inside_the_walls(tiny_site):
    assert not tiny_site.geometry.line_of_sight([1, 1], [13, 1])


def test_accessible_area(tiny_site):
    geo = tiny_site.geometry
    assert geo.is_accessible([3, 3])
    assert not geo.is_accessible([6, 5])  # inside the pillar
    assert not geo.is_accessible([20, 5])  # outside the boundary
    assert geo.is_accessible(np.array([[3, 3], [6, 5]])).tolist() == [True, False]


def test_visible_landmarks_respect_range_facing_and_occlusion(tiny_site):
    ids = lambda xy, **kw: {  # noqa: E731
        tiny_site.landmarks[i].id for i in tiny_site.geometry.visible_landmarks(xy, **kw)
    }
    assert ids([4.5, 1.5]) == {"north", "east", "south", "stall"}
    assert "east" not in ids([4, 5])  # the pillar is in the way
    # Behind the pillar seen from the west, the east board is hidden.
    assert "east" not in ids([5.2, 4.9])
    assert "east" not in ids([3, 4], max_range_m=5)
    # From just beside the east wall the east board is seen edge-on: excluded by the angle.
    assert "east" not in ids([11.5, 9.5 - 2.0], max_view_angle_deg=60)


def test_detection_likelihood_falls_off_with_angle_range_and_what_is_hidden(tiny_site):
    from sweeploc_cli.geometry.visibility import angle_factor, range_factor

    geo = tiny_site.geometry
    ids = [lm.id for lm in tiny_site.landmarks]
    east = ids.index("east")
    # A board a person sees in full (in range, facing, clear) is reported for sure.
    open_view = geo.detection_likelihood(np.array([[4.5, 1.5]]))[0]
    for k in geo.visible_landmarks([4.5, 1.5]):
        assert open_view[k] > 0.8
    # Behind the pillar the east board is hidden: 0; past its edge, a third or two thirds of
    # its sight lines are clear.
    assert geo.detection_likelihood(np.array([[5.2, 4.9]]))[0, east] == 0
    for xy, share in (([3.0, 4.75], 1 / 3), ([1.0, 4.5], 2 / 3)):
        to_viewer = np.array(xy) - geo.landmark_xy[east]
        distance = np.hypot(*to_viewer)
        in_full = angle_factor(to_viewer @ geo.landmark_facing[east] / distance)
        seen = geo.detection_likelihood(np.array([xy]))[0, east]
        assert np.isclose(seen, share * in_full * range_factor(distance), rtol=1e-5)
    # Edge-on, far or behind a board: smaller, then nothing.
    cos = np.cos(np.radians([60, 80, 84, 90, 120]))
    assert np.allclose(angle_factor(cos)[:1], 1) and angle_factor(cos)[3:].max() < 1e-6
    assert 0.4 < angle_factor(cos)[1] < 0.6 and 0.1 < angle_factor(cos)[2] < 0.3
    assert range_factor([10, 45, 60, 80]).tolist() == [1.0, 0.5, 0.0, 0.0]
