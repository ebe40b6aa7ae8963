"""The IE / AA uncertainty model (kneejax.uncertainty): the first-order propagation, the model, the paper's path."""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kneejax
from kneejax.angles import decompose_xzy, knee_rotation
from kneejax.calibration import Calibration
from kneejax.movement_calibration import _displaced
from kneejax.outputs import MAX_IE_AA_SIGMA_DEG
from kneejax.rotations import matrix_to_quat, rot_x, rot_y, rot_z
from kneejax.uncertainty import (
    MOVEMENT_MODEL,
    PAPER_MODEL,
    UncertaintyModel,
    angle_uncertainty,
    angle_variance,
    axis_jacobian,
    model_for,
    prior_cov,
)


def test_axis_jacobian_by_hand():
    """At IE = AA = 0: dIE = d_YS - cos(FE) d_YT - sin(FE) d_ZT, dAA = -d_ZS + cos(FE) d_ZT - sin(FE) d_YT."""
    j0, j90 = axis_jacobian(0.0, 0.0, 0.0), axis_jacobian(np.pi / 2, 0.0, 0.0)
    np.testing.assert_allclose(j0[1:], [[-1, 0, 1, 0], [0, 1, 0, -1]], atol=1e-6)
    np.testing.assert_allclose(j90[1:], [[0, -1, 1, 0], [-1, 0, 0, -1]], atol=1e-6)
    np.testing.assert_allclose(j0[0], 0.0, atol=1e-6)  # the superior axes fix the frames' turn about X


def test_axis_jacobian_is_the_derivative_of_eq9():
    """Central differences of kneejax's own Eq. 9 (correction held) and decomposition, axes moved by
    :func:`kneejax.movement_calibration._displaced` (the coordinates of ``axis_cov``)."""
    deg = np.array([[90.0, 0.0, 0.0], [40.0, 8.0, -5.0], [65.0, -12.0, 6.0], [5.0, 3.0, 10.0]])
    a = np.radians(deg)
    r = np.asarray(rot_x(a[:, 0]) @ rot_z(a[:, 1]) @ rot_y(a[:, 2]))
    # thigh sensor = thigh world = anatomical frame (Z up, X the hinge): the shank's orientation is the knee's
    q_s = jnp.asarray(np.stack([np.asarray(matrix_to_quat(jnp.asarray(m, jnp.float32))) for m in r]))
    q_t = jnp.tile(jnp.asarray([1.0, 0.0, 0.0, 0.0]), (len(deg), 1))
    e_z, e_x = jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray([1.0, 0.0, 0.0])
    cal = Calibration(a0_thigh=e_z, a0_shank=e_z, n_thigh=e_x, n_shank=e_x)
    h = 1e-3

    @jax.jit
    def eq9(d):
        c = _displaced(cal, d)
        return jnp.stack(decompose_xzy(knee_rotation(q_t, q_s, c.q_at_t, c.q_as_s, None)), -1)

    def angles(d):
        return np.asarray(eq9(jnp.asarray(d, jnp.float32)), np.float64)

    np.testing.assert_allclose(angles(np.zeros(4)), a, atol=1e-5)
    fd = np.stack([(angles(h * e) - angles(-h * e)) / (2 * h) for e in np.eye(4)], -1)  # (N, 3, 4)
    np.testing.assert_allclose(fd, axis_jacobian(a[:, 0], a[:, 1], a[:, 2]), atol=2e-3)


def _flexion(n=400, peak=60.0):
    fe = peak * 0.5 * (1 - np.cos(np.linspace(0, 6 * np.pi, n)))
    return np.stack([fe, np.zeros(n), np.zeros(n)], -1)


def test_common_turn_goes_into_aa_and_tilt_into_ie():
    """A turn of both frames about the superior axis leaks flexion into AA (sin FE), little into IE
    (1 - cos FE); a common tilt about the antero-posterior axis the other way round."""
    ang = _flexion()
    fe = np.radians(ang[:, 0])
    turn = angle_variance(ang, prior_cov(UncertaintyModel(common_turn_deg=10.0)), UncertaintyModel())
    np.testing.assert_allclose(turn[:, 2], (10.0 * np.sin(fe)) ** 2, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(turn[:, 1], (10.0 * (1 - np.cos(fe))) ** 2, rtol=1e-5, atol=1e-4)
    tilt = angle_variance(ang, prior_cov(UncertaintyModel(common_tilt_deg=10.0)), UncertaintyModel())
    np.testing.assert_allclose(tilt[:, 1], (10.0 * np.sin(fe)) ** 2, rtol=1e-5, atol=1e-4)
    assert np.mean(tilt[:, 1]) > 3 * np.mean(tilt[:, 2]) and np.mean(turn[:, 2]) > 3 * np.mean(turn[:, 1])


class _Angles(NamedTuple):
    fe: np.ndarray
    ie: np.ndarray
    aa: np.ndarray


def test_uncertainty_grows_with_every_figure_of_the_model():
    ang = _flexion()
    run = lambda c: _Angles(*ang.T)  # noqa: E731 - the recording's angles
    e = jnp.asarray([0.0, 0.0, 1.0])
    cal = Calibration(a0_thigh=e, a0_shank=e, n_thigh=e, n_shank=e, movement=jnp.ones(()))
    out = []
    for k in (0.0, 0.5, 1.0, 2.0):
        m = MOVEMENT_MODEL.scaled(k)
        out.append(angle_uncertainty(run, eqx.tree_at(lambda c: c.axis_cov, cal, jnp.asarray(prior_cov(m))), model=m))
    assert out[0] == (0.0, 0.0, 0.0)
    for lo, hi in zip(out, out[1:]):
        assert hi.ie > lo.ie and hi.aa > lo.aa
    # every term is a standard deviation: the whole model twice as large, twice the uncertainty
    assert out[3].ie == pytest.approx(2 * out[2].ie, rel=1e-5) and out[3].aa == pytest.approx(2 * out[2].aa, rel=1e-5)
    for field in UncertaintyModel._fields:  # and each figure on its own raises it
        more = MOVEMENT_MODEL._replace(**{field: 2 * getattr(MOVEMENT_MODEL, field)})
        v0 = angle_variance(ang, prior_cov(MOVEMENT_MODEL), MOVEMENT_MODEL).mean(0)
        v1 = angle_variance(ang, prior_cov(more), more).mean(0)
        assert np.all(v1 >= v0 - 1e-12) and np.any(v1[1:] > v0[1:]), field
    assert model_for(cal) is MOVEMENT_MODEL


def test_the_paper_path_keeps_a_small_uncertainty(fe_session):
    """A flexion-only hinge_cal (the paper's calibration): the hinge fit's own axis error only, far
    below the refusal threshold and the movement model's figure on the same recording."""
    d, s, cal = fe_session
    assert float(cal.movement) == 0 and model_for(cal) is PAPER_MODEL
    np.testing.assert_allclose(np.asarray(cal.axis_cov), prior_cov(PAPER_MODEL), rtol=1e-6)
    signals = kneejax.Signals.from_session(s)
    run = lambda c: kneejax.estimate(signals, c)  # noqa: E731
    paper = angle_uncertainty(run, cal)
    assert 0 < paper.ie < MAX_IE_AA_SIGMA_DEG and 0 < paper.aa < MAX_IE_AA_SIGMA_DEG  # not flagged, not refused
    movement = angle_uncertainty(run, eqx.tree_at(lambda c: c.axis_cov, cal, jnp.asarray(prior_cov(MOVEMENT_MODEL), jnp.float32)),
                                 model=MOVEMENT_MODEL)
    assert movement.ie > 3 * paper.ie and movement.aa > 3 * paper.aa


def test_a_paper_calibration_whose_updates_disagree_gets_a_person_s_uncertainty(fe_session):
    """Where the paper's updates show the knee is no hinge (kneejax.hinge_agreement), the paper's
    calibration gets NOT_A_HINGE_MODEL: its axis terms as axis_cov, its per-sample terms; the
    flexion-only fit's own axes as the paper's (per segment), what a person's recording cannot
    separate as the movement model's. Agreeing or unjudged updates, and a calibration from movement,
    are left as they were."""
    from kneejax.hinge_agreement import MIN_PAIRS, UpdateAgreement
    from kneejax.uncertainty import NOT_A_HINGE_MODEL, judged

    _, s, cal = fe_session
    off, on = UpdateAgreement(5.0, MIN_PAIRS), UpdateAgreement(0.2, MIN_PAIRS)
    for agreement in (None, on, UpdateAgreement(5.0, MIN_PAIRS - 1)):
        same, model = judged(cal, agreement)
        assert same is cal and model is PAPER_MODEL
    person, model = judged(cal, off)
    assert model is NOT_A_HINGE_MODEL and model_for(cal, hinge=False) is NOT_A_HINGE_MODEL
    assert (model.segment_turn_deg, model.segment_tilt_deg) == (PAPER_MODEL.segment_turn_deg, PAPER_MODEL.segment_tilt_deg)
    assert model._replace(segment_turn_deg=0.0, segment_tilt_deg=0.0) == MOVEMENT_MODEL._replace(segment_turn_deg=0.0, segment_tilt_deg=0.0)
    np.testing.assert_allclose(np.asarray(person.axis_cov), prior_cov(NOT_A_HINGE_MODEL), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(person.n_thigh), np.asarray(cal.n_thigh))  # the axes themselves unchanged
    run = lambda c: kneejax.estimate(kneejax.Signals.from_session(s), c)  # noqa: E731
    paper, no_hinge = angle_uncertainty(run, cal), angle_uncertainty(run, person, model=model)
    assert no_hinge.ie > 3 * paper.ie and no_hinge.aa > 2 * paper.aa and no_hinge.ie > MAX_IE_AA_SIGMA_DEG
    moved = eqx.tree_at(lambda c: c.movement, cal, jnp.asarray(1.0))
    kept, model = judged(moved, off)
    assert kept is moved and model is MOVEMENT_MODEL
