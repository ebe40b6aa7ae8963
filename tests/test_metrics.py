"""kneejax.metrics: hand-computed cases."""

from __future__ import annotations

import numpy as np

from kneejax import metrics


def test_beyond_fe_share_separates_what_follows_flexion_from_what_does_not():
    """A function of FE (a cubic) has nothing beyond FE; a signal independent of FE all of it; a sum
    of equal parts the share of its independent part's SD; the mask selects; a constant is NaN."""
    rng = np.random.default_rng(0)
    n = 20000
    fe = 30 + 25 * np.sin(np.linspace(0, 40 * np.pi, n))
    own = rng.standard_normal(n)
    coupled = 0.1 * fe - 2e-3 * fe**2 + 1e-5 * fe**3
    coupled = (coupled - coupled.mean()) / coupled.std()
    mask = np.ones(n, bool)
    share = metrics.beyond_fe_share(np.stack([coupled, own, coupled + own, np.ones(n)], -1), fe, mask)
    np.testing.assert_allclose(share[:3], [0.0, 1.0, np.sqrt(0.5)], atol=0.02)
    assert np.isnan(share[3])
    half = np.arange(n) < n // 2
    x = np.where(half, own, coupled)  # the first half only: all of it beyond FE
    np.testing.assert_allclose(metrics.beyond_fe_share(x[:, None], fe, half), [1.0], atol=0.02)
