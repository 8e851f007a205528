"""SR/BCR book-keeping on constructed episodes (paper: latest 15 bins)."""

import pytest

from sslbench.online.metrics import TrailingMetrics


def test_trailing_window_counts_only_latest_bins():
    m = TrailingMetrics(window=15)
    # 10 early bins that all failed and were not cleared (15 attempts each, 0 successes)
    for _ in range(10):
        m.add_bin(15, 0, False)
    # 15 later bins: 12 attempts each with 10 successes, cleared (10 objects)
    for _ in range(15):
        snap = m.add_bin(12, 10, True)
    assert snap["bins_done"] == 25
    assert snap["step"] == 10 * 15 + 15 * 12
    assert snap["trailing_success_rate"] == pytest.approx(10 / 12)
    assert snap["trailing_bin_completion_rate"] == pytest.approx(1.0)


def test_mixed_window_hand_computed():
    m = TrailingMetrics(window=3)
    m.add_bin(15, 5, False)   # falls out of the window below
    m.add_bin(11, 10, True)
    m.add_bin(15, 9, False)
    snap = m.add_bin(10, 10, True)
    # latest 3 bins: (11,10,T), (15,9,F), (10,10,T)
    assert snap["trailing_success_rate"] == pytest.approx(29 / 36)
    assert snap["trailing_bin_completion_rate"] == pytest.approx(2 / 3)
    assert snap["step"] == 51


def test_state_round_trip_and_validation():
    m = TrailingMetrics(window=2)
    m.add_bin(3, 1, False)
    m.add_bin(4, 4, True)
    again = TrailingMetrics.from_state_dict(m.state_dict())
    assert again.snapshot() == m.snapshot()
    with pytest.raises(ValueError):
        m.add_bin(2, 3, True)
    assert TrailingMetrics().snapshot()["trailing_success_rate"] == 0.0
