"""Cross-talk minimisation of the flexion axis (kneejax.crosstalk)."""

import numpy as np

from kneejax import crosstalk


def test_a_flexion_axis_turned_about_the_superior_axis_is_turned_back(fe_session):
    """Flexion only (data/pure_fe): turning both hinge axes by 6 deg about Z makes FE leak into AA;
    the search turns them back to within 0.3 deg and the AA spread falls to what it was."""
    _, s, cal = fe_session
    off = crosstalk.turned(cal, np.radians(6.0))
    base = crosstalk.aa_sd(s, cal, crosstalk.Params())
    out = crosstalk.minimise_crosstalk(s, off)
    assert out.aa_sd_before > 3 * base  # the turn made cross-talk
    assert abs(out.delta_deg + 6.0) < 0.3 and not out.at_limit
    assert out.aa_sd_after < 1.2 * base
    n_back = np.asarray(out.calibration.n_thigh)
    assert np.degrees(np.arccos(min(1.0, abs(float(n_back @ np.asarray(cal.n_thigh)))))) < 0.3


def test_never_worse_than_the_given_axes(fe_session):
    _, s, cal = fe_session
    out = crosstalk.minimise_crosstalk(s, cal)
    assert out.aa_sd_after <= out.aa_sd_before
    assert abs(out.delta_deg) < 0.5
