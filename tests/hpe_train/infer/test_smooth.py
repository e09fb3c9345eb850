"""The One Euro filter: still signals lose their jitter, moving ones keep up, reset forgets."""

from __future__ import annotations

import numpy as np

from hpe_train.infer.smooth import HandSmoother, OneEuroFilter


def test_still_noise_is_reduced_and_a_ramp_keeps_up():
    rng = np.random.default_rng(0)
    f = OneEuroFilter(min_cutoff_hz=1.0, beta=0.01)
    t = np.arange(300) / 30.0
    noisy = 100.0 + rng.normal(0.0, 3.0, (300, 21, 3))
    out = np.stack([f(x, ti) for x, ti in zip(noisy, t, strict=True)])
    assert out[60:].std() < 0.5 * noisy[60:].std()
    assert abs(out[60:].mean() - 100.0) < 0.5
    f.reset()
    ramp = 500.0 * t  # 500 mm/s
    lag = np.array([f(np.array([r]), ti)[0] for r, ti in zip(ramp, t, strict=True)])
    # Speed raises the cut-off: the lag stays well below one second's travel.
    assert abs(lag[-1] - ramp[-1]) < 50.0


def test_first_sample_and_reset_pass_unchanged():
    s = HandSmoother()
    a = np.full((21, 3), 10.0)
    np.testing.assert_array_equal(s("left", a, 0.0), a)
    assert s("left", None, 1 / 30) is None
    b = np.full((21, 3), 50.0)
    np.testing.assert_array_equal(s("left", b, 2 / 30), b)  # after a gap: no pull towards the old hand
    # Sides are independent.
    np.testing.assert_array_equal(s("right", a, 2 / 30), a)
