"""The engine's fixed buffers and running statistics: the token ring, the smoothed
action label, latency percentiles."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fhtp.runtime.smoothing import ActionSmoother
from fhtp.runtime.stats import LatencyStats
from fhtp.runtime.window import SlidingWindow


def test_window_before_full_is_real_rows_first_then_padding():
    w = SlidingWindow(4, 2)
    for i in range(3):
        w.push(np.full(2, i, np.float32), frame_index=10 + i)
    np.testing.assert_array_equal(w.rows()[:3, 0], [0, 1, 2])
    np.testing.assert_array_equal(w.valid(), [True, True, True, False])
    np.testing.assert_array_equal(w.frame_indices(), [10, 11, 12, -1])
    assert w.newest_position() == 2


def test_window_keeps_the_last_rows_oldest_first_as_a_contiguous_view():
    w = SlidingWindow(4, 3)
    store = w.rows().base
    for i in range(11):
        w.push(np.full(3, i, np.float32), frame_index=i)
        view = w.rows()
        assert view.flags.c_contiguous and view.base is store  # no copy, no reallocation
    np.testing.assert_array_equal(w.rows()[:, 0], [7, 8, 9, 10])
    np.testing.assert_array_equal(w.frame_indices(), [7, 8, 9, 10])
    assert w.valid().all() and w.newest_position() == 3


def test_window_carries_each_rows_meta_in_the_order_of_its_rows():
    w = SlidingWindow(4, 1)
    for i in range(3):
        w.push(np.full(1, i, np.float32), frame_index=i, meta=f"frame {i}")
    assert w.metas() == ["frame 0", "frame 1", "frame 2", None]  # padding carries nothing
    for i in range(3, 10):
        w.push(np.full(1, i, np.float32), frame_index=i, meta=f"frame {i}")
        assert w.metas() == [f"frame {int(r)}" for r in w.rows()[:, 0]]


def test_window_push_many_keeps_padding_flags():
    w = SlidingWindow(4, 1)
    w.push_many(np.arange(4, dtype=np.float32)[:, None], np.array([True, True, False, False]), np.array([0, 2, -1, -1]))
    np.testing.assert_array_equal(w.valid(), [True, True, False, False])


def test_smoother_keeps_its_label_until_another_leads_by_the_margin():
    s = ActionSmoother(3, alpha=1.0, margin=0.1)
    assert s.update(np.array([0.5, 0.4, 0.1]))[0] == 0
    assert s.update(np.array([0.45, 0.5, 0.05])) == (0, 0.45, False)  # leads by 0.05 only
    label, prob, changed = s.update(np.array([0.3, 0.6, 0.1]))
    assert (label, changed) == (1, True) and prob == pytest.approx(0.6)
    json.dumps([label, prob, changed])  # plain Python values: they go straight into results.jsonl


def test_smoother_averages_updates():
    s = ActionSmoother(2, alpha=0.5, margin=0.0)
    s.update(np.array([1.0, 0.0]))
    label, prob, _ = s.update(np.array([0.0, 1.0]))
    assert prob == pytest.approx(0.5)


def test_latency_percentiles_within_a_bin_of_the_exact_ones():
    rng = np.random.default_rng(0)
    samples = rng.lognormal(mean=2.0, sigma=0.7, size=5000)
    stats = LatencyStats()
    for v in samples:
        stats.add(float(v))
    for q in (50, 95, 99):
        assert stats.percentile(q) == pytest.approx(np.percentile(samples, q), rel=0.02)
    s = stats.summary()
    assert s["count"] == 5000 and s["max_ms"] == pytest.approx(samples.max(), rel=1e-4)

