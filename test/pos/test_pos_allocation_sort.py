"""The allocator's breakpoint sort: the SIMD quicksort fast path gathers exactly what the stable sort
gathers (ties in slot order), on the ties it resolves (breakpoints 0 and 1, identical EVs, padding) and
on those it hands back to the stable sort (equal breakpoints from different EVs, NaN)."""

import numpy as np
import pytest

from v2g_ros.core.pos.allocation import _padded_layout, _row_offset, _sorted_by_breakpoint


def stable_gather(work, row_offset):
    order = work[2].argsort(axis=-1, kind="stable") + row_offset
    return work.reshape(3, -1).take(order, axis=1)


def work_rows(rng, layout, n_days, n_groups, kind):
    n_max = layout.n_max
    span = rng.uniform(0.0, 6.0, (n_days, n_groups, n_max))
    rate = span + rng.uniform(0.0, 6.0, span.shape)
    special = rng.random(span.shape)
    span[special < 0.3] = 0.0  # breakpoint 0 with different rates
    rate[special < 0.1] = 0.0
    span[(special > 0.8)] = rate[(special > 0.8)]  # breakpoint 1 with different rates
    if kind == "identical":  # EVs in the same state: equal breakpoints with equal span and rate
        span[..., 5:9], rate[..., 5:9] = span[..., 4:5], rate[..., 4:5]
    if kind == "different":  # equal breakpoints from different EVs (span and rate scaled alike)
        span[..., 7], rate[..., 7] = 2.0 * span[..., 3], 2.0 * rate[..., 3]
        span[..., 3], rate[..., 3] = 3.0, 6.0
        span[..., 7], rate[..., 7] = 2.0, 4.0
    if kind == "nan":
        span[0, 0, 2] = np.nan
    padding = np.broadcast_to(layout.breakpoint_start != 0.0, span.shape)
    span[padding], rate[padding] = 0.0, 0.0
    work = np.stack([span, rate, np.broadcast_to(layout.breakpoint_start, span.shape).copy()])
    np.divide(work[0], work[1], out=work[2], where=work[1] > 0)
    return work


@pytest.mark.parametrize("kind", ["plain", "identical", "different", "nan"])
@pytest.mark.parametrize("sizes", [(13, 11, 13), (20,)])
def test_sorted_rows_equal_the_stable_sort_bit_for_bit(kind, sizes):
    rng = np.random.default_rng(len(kind) * 31 + len(sizes))
    group_index = np.repeat(np.arange(len(sizes)), sizes)
    layout = _padded_layout(group_index.tobytes(), len(sizes))
    n_days = 3
    for _ in range(20):
        work = work_rows(rng, layout, n_days, len(sizes), kind)
        row_offset = _row_offset(n_days * len(sizes), layout.n_max).reshape(n_days, len(sizes), 1)
        got = _sorted_by_breakpoint(work, layout, row_offset)
        assert got.tobytes() == stable_gather(work, row_offset).tobytes()
