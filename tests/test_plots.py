"""Plots (kneejax.plots): a figure file is produced for one estimate."""

import numpy as np
import pytest

import kneejax
from kneejax import plots


def test_plot_file_is_written(fe_session, tmp_path):
    pytest.importorskip("matplotlib")
    _, s, cal = fe_session
    r = kneejax.estimate(s, cal)
    out = plots.plot_result(s, r, cal, tmp_path / "fig.png", title="test")
    data = open(out, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert list(tmp_path.glob(".tmp-*")) == []


def test_yaw_of_hinge_is_heading():
    q = np.array([[np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)]])  # 45 deg about z
    np.testing.assert_allclose(plots.yaw_of_hinge(q, np.array([1.0, 0, 0])), [45.0], atol=1e-4)
