"""``followme_core.runtime``'s conversion of a graph's output to positions (numpy only)."""

from __future__ import annotations

import numpy as np

from followme_core.runtime import absolute_positions, relative_positions

DISPLACEMENTS = {"outputs": {"future": {"kind": "displacements"}}}
POSITIONS = {"outputs": {"future": {}}}


def test_displacements_sum_to_the_same_positions_in_either_layout():
    future = np.random.default_rng(0).normal(size=(2, 3, 5, 7, 2)).astype(np.float32)  # [B, C, K, T, 2]
    positions = relative_positions(DISPLACEMENTS, future)
    np.testing.assert_array_equal(positions, np.cumsum(future.astype(np.float64), axis=-2))
    assert positions.dtype == np.float64
    assert positions[..., 0].strides[-1] == 8  # each coordinate's frames side by side
    np.testing.assert_array_equal(relative_positions(POSITIONS, future), future.astype(np.float64))


def test_absolute_positions_add_each_windows_origin_and_leave_the_output_alone():
    future = np.ones((2, 4, 3, 2), np.float32)  # [B, K, T, 2]
    origin = np.array([[100.0, -5.0], [0.0, 7.0]])
    positions = absolute_positions(DISPLACEMENTS, future, origin)
    np.testing.assert_array_equal(positions[1, 2, :, 1], [8.0, 9.0, 10.0])
    np.testing.assert_array_equal(positions[0, 0, -1], [103.0, -2.0])
    np.testing.assert_array_equal(future, 1.0)
