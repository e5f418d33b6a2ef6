"""warpsheet.core.launches: a replayed launch does what wp.launch does with the same arguments,
and a launch with any argument changed (array, address, scalar bits, object) runs with the new
value, never with a recorded one."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from warpsheet.core.launches import Launcher

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick


@wp.kernel(enable_backward=False, module="unique")
def axpy(x: wp.array(dtype=wp.float64), a: wp.float64, shift: int, y: wp.array(dtype=wp.float64)):
    """y[i] = a * x[i] + shift."""
    i = wp.tid()
    y[i] = a * x[i] + wp.float64(shift)


@wp.kernel(enable_backward=False, module="unique")
def scaled(x: wp.array(dtype=wp.float64), a: float, y: wp.array(dtype=wp.float64)):
    """y[i] = a * x[i] (the sign of a zero a survives: -0.0 * 1 = -0.0)."""
    i = wp.tid()
    y[i] = wp.float64(a) * x[i]


@wp.kernel(enable_backward=False, module="unique")
def add_matrix_row(m: wp.mat33d, y: wp.array(dtype=wp.float64)):
    i = wp.tid()
    y[i] = y[i] + m[0, i]


@pytest.fixture
def launch(cpu):
    return Launcher(cpu)


def reference(x, a, shift):
    return a * x + shift


def test_replay_repeats_wp_launch_bit_for_bit_and_records_once(launch, rng):
    x = wp.array(rng.standard_normal(37), dtype=wp.float64)
    y, z = wp.zeros(37, dtype=wp.float64), wp.zeros(37, dtype=wp.float64)
    for _ in range(3):
        launch(axpy, 37, [x, wp.float64(1.5), 2, y])
    wp.launch(axpy, dim=37, inputs=[x, wp.float64(1.5), 2, z])
    assert np.array_equal(y.numpy(), z.numpy())
    assert launch.recorded == 1
    x.assign(rng.standard_normal(37))  # new contents, same array: the replay reads them
    launch(axpy, 37, [x, wp.float64(1.5), 2, y])
    assert np.array_equal(y.numpy(), reference(x.numpy(), 1.5, 2))
    assert launch.recorded == 1


def test_changed_arguments_are_not_replayed_with_old_values(launch, rng):
    xs = [wp.array(rng.standard_normal(16), dtype=wp.float64) for _ in range(2)]
    y = wp.zeros(16, dtype=wp.float64)
    cases = [(xs[0], 2.0, 0), (xs[1], 2.0, 0), (xs[0], 3.0, 0), (xs[0], 3.0, 5), (xs[0], 3.0, 0)]
    for x, a, shift in cases:
        launch(axpy, 16, [x, a, shift, y])
        assert np.array_equal(y.numpy(), reference(x.numpy(), a, shift)), (a, shift)
    assert launch.recorded == 4  # the last case repeats the third
    # A float and a Warp scalar of the same value are the same argument to the kernel.
    launch(axpy, 16, [xs[0], wp.float64(3.0), 0, y])
    assert np.array_equal(y.numpy(), reference(xs[0].numpy(), 3.0, 0))


def test_negative_zero_is_its_own_argument(launch):
    x = wp.array(np.full(4, 1.0), dtype=wp.float64)
    y = wp.zeros(4, dtype=wp.float64)
    launch(scaled, 4, [x, 0.0, y])
    assert not np.any(np.signbit(y.numpy()))
    launch(scaled, 4, [x, -0.0, y])
    assert np.all(np.signbit(y.numpy()))  # -0.0 only if -0.0 reached the kernel
    launch(scaled, 4, [x, 0.0, y])
    assert not np.any(np.signbit(y.numpy()))


def test_a_new_array_and_a_new_dimension_are_launched_as_given(launch, rng):
    y = wp.zeros(8, dtype=wp.float64)
    for size in (8, 5, 8):
        x = wp.array(rng.standard_normal(8), dtype=wp.float64)  # a fresh array each time
        y.zero_()
        launch(axpy, size, [x, 1.0, 0, y])
        expected = np.where(np.arange(8) < size, x.numpy(), 0.0)
        assert np.array_equal(y.numpy(), expected)


def test_objects_match_only_themselves(launch):
    y = wp.zeros(3, dtype=wp.float64)
    for scale in (1.0, 2.0):
        m = wp.mat33d(*(scale * np.arange(9.0)))  # a new matrix object of other values
        y.zero_()
        launch(add_matrix_row, 3, [m, y])
        assert np.array_equal(y.numpy(), scale * np.arange(3.0))


def test_capacity_drops_the_oldest_and_zero_size_runs_nothing(cpu, rng):
    launch = Launcher(cpu, capacity=2)
    x = wp.array(rng.standard_normal(4), dtype=wp.float64)
    y = wp.zeros(4, dtype=wp.float64)
    for a in (1.0, 2.0, 3.0, 1.0):
        launch(axpy, 4, [x, a, 0, y])
        assert np.array_equal(y.numpy(), reference(x.numpy(), a, 0))
    assert len(launch._commands) == 2 and launch.recorded == 4  # 1.0 was dropped, then recorded again
    y.zero_()
    launch(axpy, 0, [x, 1.0, 0, y])
    assert not np.any(y.numpy())
