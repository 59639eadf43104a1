"""The one running-metrics implementation that simulate and run_batch share (metrics.py)."""

import numpy as np

from pneuseal_mj.metrics import RunningMetrics


def test_a_sample_folded_in_as_a_block_or_across_simulations_gives_the_same_bits():
    """simulate adds chunks of one simulation, run_batch one sample of many: for one sample the
    two must be the same arithmetic, so the batch/single-run agreement is only summation order."""
    rng = np.random.default_rng(0)
    settle = np.array([0.0, 0.5, 0.2])
    block = RunningMetrics(2, settle, nsim=3)
    sample = RunningMetrics(2, settle, nsim=3)
    ids = np.arange(3)
    for k in range(40):
        tk = k * 0.025
        e, f = rng.normal(0, 1e-3, (3, 2)), rng.normal(0, 50.0, (3, 2))
        for i in ids:
            block.add_block(
                i, np.array([tk]), e[i : i + 1], f[i : i + 1], np.zeros((1, 2), dtype=bool)
            )
        sample.add_sample(ids, tk, e.copy(), f.copy())
    for name in ("simulated", "after_settle", "sum_e2", "max_e", "sum_f2", "max_f"):
        assert np.array_equal(getattr(block, name), getattr(sample, name)), name
    assert block.after_settle.tolist() == [40, 20, 32]
    assert [block.unit(u, i) for i in ids for u in range(2)] == [
        sample.unit(u, i) for i in ids for u in range(2)
    ]


def test_no_sample_after_the_settle_time_gives_none_not_nan():
    m = RunningMetrics(1, 1.0)
    m.add_block(
        0, np.arange(5) * 0.1, np.ones((5, 1)), np.ones((5, 1)), np.zeros((5, 1), dtype=bool)
    )
    assert m.unit(0) == {
        "samples_after_settle": 0,
        "rms_error_rad": None,
        "max_abs_error_rad": None,
        "rms_force_n": None,
        "max_abs_force_n": None,
    }
    assert m.simulated[0] == 5
