"""Eq. 4 and the 288-view grid."""
import pytest

from cad_store import bins


def test_eq4_angle_from_bin():
    # angle = 15 * (bin + offset): bin 3, offset 0.4 -> 51 degrees
    assert bins.angle_from_bin(3, 0.4) == pytest.approx(51.0)
    assert bins.angle_from_bin(23, 0.999) == pytest.approx(359.985)


def test_bins_of_uses_reference_labels():
    (ab, ao), (eb, eo), (ib, io) = bins.bins_of(50.0, -80.0, 0.0)
    assert (ab, eb, ib) == (3, 0, 12)  # e + 90 = 10 -> bin 0; (0 + 180) % 360 = 180 -> bin 12
    assert ao == pytest.approx(5 / 15) and eo == pytest.approx(10 / 15) and io == pytest.approx(0)
    a, e, i = bins.angles_from_bins(ab, eb, ib, (ao, eo, io))
    assert (a, e, i) == pytest.approx((50.0, -80.0, 0.0))


def test_views_and_neighbours():
    assert bins.N_VIEWS == 288
    v = bins.view_of(7.0, 5.0)
    assert bins.view_angles(v) == pytest.approx((7.5, 7.5))
    n = bins.neighbours(bins.view_index(0, 0))
    assert len(n) == 6  # elevation clamps at the bottom row, azimuth wraps
    assert bins.view_index(23, 1) in n
    assert len(bins.neighbours(bins.view_index(5, 5))) == 9
