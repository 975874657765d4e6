"""Court geometry against the numbers of shared/spec/formats.md, typed in here independently."""

import numpy as np
import pytest

from hawkeye import court

MM = 0.001

# (area, x-range, y-range) to the outer edges of the in-area, from the spec's text.
SPEC_AREAS = {
    "singles_rally": ((-2.59, 2.59), (-6.70, 6.70)),
    "doubles_rally": ((-3.05, 3.05), (-6.70, 6.70)),
    "singles_far_right_service": ((0.0, 2.59), (1.98, 6.70)),
    "singles_far_left_service": ((-2.59, 0.0), (1.98, 6.70)),
    "singles_near_right_service": ((0.0, 2.59), (-6.70, -1.98)),
    "singles_near_left_service": ((-2.59, 0.0), (-6.70, -1.98)),
    "doubles_far_right_service": ((0.0, 3.05), (1.98, 5.94)),
    "doubles_far_left_service": ((-3.05, 0.0), (1.98, 5.94)),
    "doubles_near_right_service": ((0.0, 3.05), (-5.94, -1.98)),
    "doubles_near_left_service": ((-3.05, 0.0), (-5.94, -1.98)),
}

# Every painted strip edge of the spec table: (axis, coordinate).
SPEC_STRIP_EDGES = [("y", s * v) for v in (6.66, 6.70, 5.90, 5.94, 1.98, 2.02) for s in (1, -1)]
SPEC_STRIP_EDGES += [("x", s * v) for v in (3.01, 3.05, 2.55, 2.59, 0.02) for s in (1, -1)]


def _areas():
    return {a.name: a for a in court.all_areas()}


def test_all_areas_match_spec():
    areas = _areas()
    assert set(areas) == set(SPEC_AREAS)
    for name, ((x0, x1), (y0, y1)) in SPEC_AREAS.items():
        a = areas[name]
        assert (a.x_min, a.x_max, a.y_min, a.y_max) == pytest.approx((x0, x1, y0, y1), abs=1e-12)


@pytest.mark.parametrize("name", sorted(SPEC_AREAS))
def test_margin_one_mm_either_side_of_every_area_edge(name):
    area = _areas()[name]
    (x0, x1), (y0, y1) = SPEC_AREAS[name]
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    for x_edge, inward in ((x0, 1), (x1, -1)):
        for y in np.linspace(y0 + 0.01, y1 - 0.01, 7):
            assert court.margin_m(x_edge + inward * MM, y, area) == pytest.approx(MM, abs=1e-9)
            assert court.margin_m(x_edge - inward * MM, y, area) == pytest.approx(-MM, abs=1e-9)
            assert court.margin_m(x_edge, y, area) == pytest.approx(0.0, abs=1e-12)
            assert court.call_for(court.margin_m(x_edge, y, area)) == "IN"  # on the line is IN
    for y_edge, inward in ((y0, 1), (y1, -1)):
        assert court.margin_m(xm, y_edge + inward * MM, area) == pytest.approx(MM, abs=1e-9)
        assert court.margin_m(xm, y_edge - inward * MM, area) == pytest.approx(-MM, abs=1e-9)
        assert court.call_for(court.margin_m(xm, y_edge - inward * MM, area)) == "OUT"
    _ = ym


@pytest.mark.parametrize("name", sorted(SPEC_AREAS))
def test_one_mm_either_side_of_every_line_edge(name):
    """For every strip edge of the spec, the call 1 mm each side agrees with the spec rectangle."""
    area = _areas()[name]
    (x0, x1), (y0, y1) = SPEC_AREAS[name]
    for axis, edge in SPEC_STRIP_EDGES:
        for off in (-MM, MM):
            if axis == "x":
                y = (y0 + y1) / 2
                pts = [(edge + off, y)]
            else:
                x = (x0 + x1) / 2
                pts = [(x, edge + off)]
            for px, py in pts:
                expected_in = x0 <= px <= x1 and y0 <= py <= y1
                got = court.call_for(court.margin_m(px, py, area))
                assert got == ("IN" if expected_in else "OUT"), (name, axis, edge, off)


def test_margin_beyond_a_corner_is_euclidean():
    a = court.rally_area("singles")
    assert court.margin_m(2.59 + 0.03, 6.70 + 0.04, a) == pytest.approx(-0.05)


def test_margin_vectorised():
    a = court.rally_area("doubles")
    m = court.margin_m(np.array([0.0, 3.06]), np.array([0.0, 0.0]), a)
    assert m.shape == (2,)
    assert m[0] == pytest.approx(3.05) and m[1] == pytest.approx(-0.01)


def test_line_strips_match_spec_table():
    widths = {round(s.x_max - s.x_min, 6) for s in court.LINE_STRIPS if "side" in s.name}
    assert widths == {0.04}
    assert court.is_on_line(2.57, 0.5) and court.is_on_line(0.0, 4.0)
    assert not court.is_on_line(0.0, 1.0)  # centre line stops at the short service line
    assert court.is_on_line(1.0, -6.68) and not court.is_on_line(1.0, -6.65)


def test_landmarks():
    names, xyz = court.landmark_array()
    assert len(names) == len(set(names)) == 33
    assert court.LANDMARKS_BY_NAME["far_left_doubles_corner"].xyz_m == (-3.03, 6.68, 0.0)
    floor = xyz[xyz[:, 2] == 0]
    assert len(floor) == 30
    # every floor landmark is the crossing of two line centre-lines: on two strips' middles
    for x, y, _ in floor:
        assert court.is_on_line(x, y)
    assert court.LANDMARKS_BY_NAME["left_post_top"].xyz_m == (-3.05, 0.0, 1.55)
    assert court.LANDMARKS_BY_NAME["net_tape_centre"].xyz_m == (0.0, 0.0, 1.524)


def test_receiving_service_court_is_diagonal():
    a = court.receiving_service_court("singles", server_x_m=1.0, server_y_m=-3.0)
    assert a.name == "singles_far_left_service"
    b = court.receiving_service_court("doubles", server_x_m=-1.0, server_y_m=3.0)
    assert b.name == "doubles_near_right_service"


def test_net_height():
    assert court.net_top_height_m(0.0) == pytest.approx(1.524)
    assert court.net_top_height_m(3.05) == pytest.approx(1.55)


def test_bad_discipline():
    with pytest.raises(ValueError):
        court.rally_area("mixed")
