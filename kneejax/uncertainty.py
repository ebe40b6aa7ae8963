"""How far a recording's IE / AA can be from a lab's: the axes' uncertainty and what the data cannot separate.

The angles kneejax reports are those of its anatomical frames (Eqs. 1-4: ``Z`` the still stand's
gravity, ``X`` the fitted hinge). A lab (or any anatomical convention) builds its frames from
landmarks, and a knee has no single hinge, so the two sets of frames differ by rotations the
recording cannot show: the fit's own scatter (the sandwich covariance of
:mod:`kneejax.movement_calibration`), and a model error that every part of the recording
shares. :class:`UncertaintyModel` says how large that model error is, per source, and
:func:`uncertainty_of` (:func:`angle_uncertainty` for the summary) propagates all of it to the
angles, sample by sample, at the recording's own flexion.

First-order propagation (:func:`axis_jacobian`)
-----------------------------------------------
Displace the hinge axes by ``d = (d_YT, d_ZT, d_YS, d_ZS)`` rad towards each segment's
anatomical ``Y`` and ``Z`` (the coordinates of ``Calibration.axis_cov``). Moving ``X`` towards
``Y`` turns the frame about ``Z`` by ``d_Y``; towards ``Z`` turns it about ``Y`` by ``-d_Z``. So
the frames turn by ``a = (0, -d_ZT, d_YT)`` (thigh) and ``b = (0, -d_ZS, d_YS)`` (shank), in
their own coordinates, and Eq. 9 becomes ``R' = R(a)^T R R(b) = R (I + [b - R^T a]x)`` to first
order (the correction ``C_WT/WS`` held: it aligns kneejax's own axes, and cannot see how they
differ from anatomical ones). With ``R = Rx(FE) Rz(IE) Ry(AA)`` a right perturbation ``c``
changes the angles by ``M^-1 c``, ``M = [Ry^T Rz^T e_x, Ry^T e_z, e_y]``. At ``IE = AA = 0``::

    dIE = d_YS - cos(FE) d_YT - sin(FE) d_ZT
    dAA = -d_ZS + cos(FE) d_ZT - sin(FE) d_YT

A turn about the superior axis (``d_Y``) goes into IE while the knee is straight and into AA as it
flexes; a tilt about the antero-posterior axis (``d_Z``) the other way round. A turn common to
both frames (``d_YT = d_YS = u``) gives ``dIE = (1 - cos FE) u``, ``dAA = -sin(FE) u``: the
classic flexion cross-talk into AA (Piazza & Cavanagh 2000); a common tilt ``v`` gives
``dIE = -sin(FE) v``. How the error splits between IE and AA so depends on the recording's
flexion and on the direction of the axis error, which an isotropic covariance gets wrong.

The model (:class:`UncertaintyModel`, figures in degrees, 1 sigma)
------------------------------------------------------------------
Axis terms (in ``axis_cov``, :func:`prior_cov`): a **common** turn and tilt of both frames (the
knee's flexion axis as kneejax finds it against the anatomical one, seen alike from both
segments) and a **per-segment** turn and tilt (each segment's axis estimated on its own).
Per-sample terms (in :func:`angle_uncertainty` only): the **heading** of the two world frames
between the correction's updates (a turn of the thigh's frame about its superior axis, to first
order, where the thigh is near upright), **soft tissue** (the IMU on the skin turning about the
bone), and the **coupling** of IE / AA with flexion that a functional axis absorbs (a figure per
degree of flexion). :data:`MOVEMENT_MODEL` is for a calibration from ordinary movement,
:data:`PAPER_MODEL` for the paper's flexion-only ``hinge_cal``; docs/calibration.md gives where
each figure comes from and what it gives on simulated people and real walking.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from .rotations import rot_x, rot_y, rot_z


class UncertaintyModel(NamedTuple):
    """What a recording cannot separate from the knee's own IE / AA (1 sigma; docs/calibration.md).

    Attributes:
        common_turn_deg: both frames turned together about their superior axis ``Z`` (deg).
        common_tilt_deg: both frames turned together about their antero-posterior axis ``Y`` (deg).
        segment_turn_deg: each frame on its own about its ``Z`` (deg).
        segment_tilt_deg: each frame on its own about its ``Y`` (deg).
        heading_deg: the two world frames' relative heading between the correction's updates (deg).
        tissue_ie_deg, tissue_aa_deg: soft tissue, per sample (deg).
        coupling_ie, coupling_aa: IE / AA that come with flexion and that the axes absorb, deg per
            deg of flexion (per sample, times ``|FE|``).
    """

    common_turn_deg: float = 0.0
    common_tilt_deg: float = 0.0
    segment_turn_deg: float = 0.0
    segment_tilt_deg: float = 0.0
    heading_deg: float = 0.0
    tissue_ie_deg: float = 0.0
    tissue_aa_deg: float = 0.0
    coupling_ie: float = 0.0
    coupling_aa: float = 0.0

    def scaled(self, factor: float) -> UncertaintyModel:
        """Every figure times ``factor``."""
        return UncertaintyModel(*(factor * v for v in self))


#: a calibration from ordinary movement (docs/calibration.md, "IE/AA uncertainty in the summary"): the
#: landmark frames' transverse-plane scatter about a functional axis, the joint line's tilt at
#: stance, each segment's own fit, the heading of two IMUs' worlds in a lab, skin on bone, screw-home
#: and valgus coupling
MOVEMENT_MODEL = UncertaintyModel(common_turn_deg=6.0, common_tilt_deg=3.0, segment_turn_deg=3.0, segment_tilt_deg=2.0,
                                  heading_deg=5.0, tissue_ie_deg=3.0, tissue_aa_deg=2.0, coupling_ie=0.10, coupling_aa=0.05)
#: the paper's calibration, from a flexion-only movement: the hinge fit's own axis error on a
#: hinge (0.1-1.7 deg on the knee analog, docs/calibration.md); the world frames re-aligned at
#: every update (Eqs. 10-13) and no coupling by the protocol
PAPER_MODEL = UncertaintyModel(segment_turn_deg=1.0, segment_tilt_deg=1.0)


#: the paper's calibration of a knee that is no hinge, its updates disagreeing
#: (:mod:`kneejax.hinge_agreement`: a person's knee, whose IE / AA come with its flexion): the
#: flexion-only fit's own axes (:data:`PAPER_MODEL`'s per-segment terms), and what a person's
#: recording cannot separate, as for :data:`MOVEMENT_MODEL` (the flexion-only movement's
#: functional axis against the landmarks' and the stance tilt, the heading between the stands
#: where its correction updates, skin on bone, the coupling the axis absorbs)
NOT_A_HINGE_MODEL = MOVEMENT_MODEL._replace(segment_turn_deg=PAPER_MODEL.segment_turn_deg,
                                            segment_tilt_deg=PAPER_MODEL.segment_tilt_deg)


def model_for(calibration: Any, hinge: bool = True) -> UncertaintyModel:
    """:data:`MOVEMENT_MODEL` for a calibration from ordinary movement (``calibration.movement``),
    else :data:`PAPER_MODEL`, or :data:`NOT_A_HINGE_MODEL` where ``hinge`` is false (the paper's
    updates showed the knee is no hinge)."""
    if float(np.asarray(calibration.movement)) > 0:
        return MOVEMENT_MODEL
    return PAPER_MODEL if hinge else NOT_A_HINGE_MODEL


def judged(calibration: Any, agreement: Any = None) -> tuple[Any, UncertaintyModel]:
    """The calibration and model a recording's uncertainty is of, once the paper's updates are
    judged (``agreement``: :class:`kneejax.hinge_agreement.UpdateAgreement`, ``None`` where they
    were not). Where they disagree, the paper's calibration gets :data:`NOT_A_HINGE_MODEL`'s axis
    terms as its ``axis_cov`` (the flexion-only fit has no scatter term: its ``axis_cov`` is
    :data:`PAPER_MODEL`'s prior alone; an all-zero ``axis_cov``, not estimated, stays so); otherwise
    both are as they were."""
    model = model_for(calibration, hinge=agreement is None or agreement.agrees)
    cov = np.asarray(calibration.axis_cov)
    if model is not NOT_A_HINGE_MODEL or not cov.any():
        return calibration, model
    return dataclasses.replace(calibration, axis_cov=prior_cov(model).astype(cov.dtype)), model


def prior_cov(model: UncertaintyModel) -> np.ndarray:
    """The axis terms of ``model`` as a ``(4, 4)`` covariance of ``(d_YT, d_ZT, d_YS, d_ZS)``, rad^2
    (``Calibration.axis_cov``'s coordinates): the common turn and tilt fully correlated between
    the segments, the per-segment ones independent. (A turn about ``Z`` is a displacement towards
    ``Y``, a tilt about ``Y`` one towards ``-Z``; the sign does not change a variance.)"""
    turn, tilt = np.radians(model.common_turn_deg) ** 2, np.radians(model.common_tilt_deg) ** 2
    common = np.array([[turn, 0, turn, 0], [0, tilt, 0, tilt], [turn, 0, turn, 0], [0, tilt, 0, tilt]])
    own = np.radians([model.segment_turn_deg, model.segment_tilt_deg] * 2) ** 2
    return common + np.diag(own)


#: the frame's rotation vector (in its own coordinates) per rad of ``(d_Y, d_Z)`` (module docstring)
_TURN = np.array([[0.0, 0.0], [0.0, -1.0], [1.0, 0.0]])


def axis_jacobian(fe, ie, aa) -> np.ndarray:
    """First-order change of ``(FE, IE, AA)`` per rad of axis displacement ``(d_YT, d_ZT, d_YS, d_ZS)``.

    Args:
        fe, ie, aa: knee angles, rad, any matching shapes ``S`` (Eq. 9's ``Rx(FE) Rz(IE) Ry(AA)``).

    Returns:
        ``S + (3, 4)``, rad per rad: ``M^-1 [-R^T P, P]`` (module docstring), the correction held.
    """
    fe, ie, aa = (np.asarray(v, np.float64) for v in np.broadcast_arrays(fe, ie, aa))
    rx, rz, ry = (np.asarray(r(v), np.float64) for r, v in ((rot_x, fe), (rot_z, ie), (rot_y, aa)))
    r_t = np.swapaxes(rx @ rz @ ry, -1, -2)
    ry_t, rz_t = np.swapaxes(ry, -1, -2), np.swapaxes(rz, -1, -2)
    m = np.stack([(ry_t @ rz_t)[..., :, 0], ry_t[..., :, 2], np.broadcast_to([0.0, 1.0, 0.0], fe.shape + (3,))], -1)
    c = np.concatenate([-r_t @ _TURN, np.broadcast_to(_TURN, fe.shape + (3, 2))], -1)
    return np.linalg.solve(m, c)


class AngleUncertainty(NamedTuple):
    """RMS over a recording of the 1-sigma error of each angle that the uncertainty implies, deg."""

    fe: float
    ie: float
    aa: float


def angle_variance(angles_deg, axis_cov, model: UncertaintyModel) -> np.ndarray:
    """Per-sample variance of ``(FE, IE, AA)``, deg^2, ``(N, 3)``: ``axis_cov`` ((4, 4), rad^2)
    through :func:`axis_jacobian` at each sample's ``angles_deg`` ((N, 3), deg), plus the per-sample
    terms of ``model`` (heading as a thigh turn about its superior axis, soft tissue, coupling)."""
    a = np.radians(np.asarray(angles_deg, np.float64))
    jac = axis_jacobian(a[:, 0], a[:, 1], a[:, 2])
    cov = np.asarray(axis_cov, np.float64) + np.diag([np.radians(model.heading_deg) ** 2, 0.0, 0.0, 0.0])
    var = np.degrees(np.degrees(np.einsum("nij,jk,nik->ni", jac, cov, jac)))
    fe = np.abs(np.asarray(angles_deg, np.float64)[:, 0])
    var[:, 1] += model.tissue_ie_deg**2 + (model.coupling_ie * fe) ** 2
    var[:, 2] += model.tissue_aa_deg**2 + (model.coupling_aa * fe) ** 2
    return var


def uncertainty_of(angles_deg, calibration: Any, valid=None, model: UncertaintyModel | None = None) -> AngleUncertainty:
    """The uncertainty of one recording's angles: RMS over its samples of the 1-sigma error, deg.

    ``Calibration.axis_cov`` (the fit's scatter and the axis terms of the model) and the per-sample
    terms of ``model`` (default :func:`model_for` the calibration) through :func:`angle_variance`
    at the recording's own angles.

    Args:
        angles_deg: (N, 3) FE, IE, AA of the recording, deg (either knee's signs: the figures are the same).
        calibration: the recording's calibration.
        valid: (N,) bool, the samples to average over (default all; non-finite angles are left out).
        model: the per-sample terms (the axis terms are those already in ``axis_cov``).
    """
    model = model_for(calibration) if model is None else model
    angles = np.asarray(angles_deg, np.float64)
    keep = np.all(np.isfinite(angles), axis=1)
    if valid is not None:
        keep &= np.asarray(valid, bool)
    if not keep.any():
        return AngleUncertainty(0.0, 0.0, 0.0)
    rms = np.sqrt(np.mean(angle_variance(angles[keep], calibration.axis_cov, model), axis=0))
    return AngleUncertainty(fe=float(rms[0]), ie=float(rms[1]), aa=float(rms[2]))


def angle_uncertainty(estimate_fn: Callable[[Any], Any], calibration: Any, valid=None,
                      model: UncertaintyModel | None = None) -> AngleUncertainty:
    """:func:`uncertainty_of` the angles ``estimate_fn(calibration)`` gives: ``estimate_fn`` maps a
    calibration to a :class:`kneejax.estimator.Result` of the recording (e.g.
    ``lambda c: kneejax.estimate(signals, c, params)``), run once; the rest as :func:`uncertainty_of`."""
    result = estimate_fn(calibration)
    angles = np.stack([np.asarray(getattr(result, a), np.float64) for a in ("fe", "ie", "aa")], axis=-1)
    return uncertainty_of(angles, calibration, valid, model)
