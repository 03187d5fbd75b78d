"""resampling: one resampler (by index or by time) and the minimum-jerk blend."""

import numpy as np
import pytest

from coadapt_ros.util.resampling import minimum_jerk, resample


def test_resample_by_index_keeps_the_ends_and_interpolates_linearly():
    line = np.column_stack([np.arange(5.0), 2.0 * np.arange(5.0)])
    out = resample(line, 9)
    np.testing.assert_allclose(out[:, 0], np.linspace(0.0, 4.0, 9))
    np.testing.assert_allclose(out[:, 1], 2.0 * np.linspace(0.0, 4.0, 9))


def test_resample_by_time_spaces_the_output_evenly_in_time():
    times = np.array([0.0, 0.1, 0.3, 0.4])
    positions = np.column_stack([times, 2 * times])
    np.testing.assert_allclose(resample(positions, 4, times)[:, 1], 2 * np.linspace(0, 0.4, 4))
    uneven = np.array([0.0, 0.1, 1.0])
    values = np.arange(6.0).reshape(3, 2)
    out = resample(values, 5, uneven)
    np.testing.assert_allclose(out[[0, -1]], values[[0, -1]])
    np.testing.assert_allclose(out[1], values[1] + (0.25 - 0.1) / 0.9 * (values[2] - values[1]))


def test_resample_never_modifies_its_input():
    values = np.arange(6.0).reshape(3, 2)
    kept = values.copy()
    resample(values, 7)
    np.testing.assert_array_equal(values, kept)


@pytest.mark.parametrize('values, n_steps, times, match', [
    (np.zeros((1, 3)), 5, None, 'shape'),
    (np.zeros(4), 5, None, 'shape'),
    (np.zeros((4, 2)), 1, None, 'n_steps'),
    (np.zeros((4, 2)), 3.0, None, 'n_steps'),
    (np.zeros((4, 2)), True, None, 'n_steps'),
    (np.zeros((4, 2)), 5, [0.0, 1.0, 2.0], 'times'),
    (np.zeros((4, 2)), 5, [0.0, 1.0, np.nan, 3.0], 'times'),
    (np.zeros((4, 2)), 5, [0.0, 1.0, 1.0, 3.0], 'increasing'),
])
def test_resample_names_bad_input(values, n_steps, times, match):
    with pytest.raises(ValueError, match=match):
        resample(values, n_steps, times)


def test_minimum_jerk_rises_from_rest_to_rest():
    u = np.linspace(0.0, 1.0, 101)
    blend = minimum_jerk(u)
    assert blend[0] == 0.0 and blend[-1] == 1.0 and blend[50] == pytest.approx(0.5)
    assert np.all(np.diff(blend) > 0.0)
    speed = np.gradient(blend, u)
    assert abs(speed[0]) < 1e-3 and abs(speed[-1]) < 1e-3
    assert np.max(speed) == pytest.approx(1.875, abs=1e-3)   # the peak at half way
    np.testing.assert_array_equal(minimum_jerk([-1.0, 2.0]), [0.0, 1.0])
