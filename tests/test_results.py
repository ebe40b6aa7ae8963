"""Result codes of the estimate (kneejax.estimator.RESULTS): each computed inside the compiled
estimate, per trial in a batch, read (not recomputed) by the command line; and a result without a
correction carries none."""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import kneejax
from kneejax import RESULTS, Params
from kneejax.cli import main


def _code(result) -> str:
    """The name of a single result code."""
    names = ("successful", "no_updates", "long_gap", "ill_conditioned", "nonfinite")
    name = next(n for n in names if bool(result.result == getattr(RESULTS, n)))
    assert result.status == name  # the public name of the code
    return name


def _with_nan(signals, field, index):
    x = np.array(getattr(signals, field))
    x[index] = np.nan
    return dataclasses.replace(signals, **{field: jnp.asarray(x)})


@pytest.fixture(scope="module")
def one(fe_session):
    """One recording as Signals and its calibration (every case below shares one compiled estimate)."""
    _, s, cal = fe_session
    return kneejax.Signals.from_session(s), cal


def test_each_code_from_the_estimate(one):
    signals, cal = one
    assert _code(kneejax.estimate(signals, cal)) == "successful"
    # long gap: against Params.max_gap_s (traced: no new compilation)
    r = kneejax.estimate(signals, cal, Params(max_gap_s=0.05))
    assert float(r.longest_gap_s) > 0.05 and _code(r) == "long_gap"
    assert "max_gap_s" in RESULTS[r.result]
    assert _code(kneejax.estimate(signals, cal, Params(max_gap_s=float(r.longest_gap_s) + 0.1))) == "successful"
    # no updates
    assert _code(kneejax.estimate(signals, cal, Params(acc_tol=0.0, tilt_max=0.0, rate_min=1e3))) == "no_updates"
    # a poorly conditioned calibration: identifiability, sign agreement, or NaN in either
    for field, value in (("identifiability", 1e-3), ("sign_agreement", 0.1), ("identifiability", np.nan)):
        bad = eqx.tree_at(lambda c: getattr(c, field), cal, jnp.asarray(value, jnp.float32))
        assert _code(kneejax.estimate(signals, bad)) == "ill_conditioned", field
    # a non-finite sample makes non-finite angles: reported, and first among the codes
    nan = _with_nan(signals, "thigh_quat", 700)
    r = kneejax.estimate(nan, cal)
    assert not np.isfinite(np.asarray(r.fe)[700]) and _code(r) == "nonfinite"
    bad = eqx.tree_at(lambda c: c.identifiability, cal, jnp.asarray(1e-3, jnp.float32))
    assert _code(kneejax.estimate(nan, bad, Params(max_gap_s=0.05))) == "nonfinite"
    # optimistix-style: throw=True raises with the code's message
    with pytest.raises(Exception, match="non-finite"):
        kneejax.estimate(nan, cal, throw=True)
    kneejax.estimate(signals, cal, throw=True)  # successful: no error


def test_codes_are_per_trial_in_a_batch(fe_session):
    _, s, cal = fe_session
    batch, lengths = kneejax.batch_windows(s, s.trials)
    short = int(np.argmin(lengths))
    gyr_zero = np.array(batch.thigh_gyr)
    quat = np.array(batch.thigh_quat)
    others = [k for k in range(len(lengths)) if k != short]
    quat[others[0], 10] = np.nan  # a real sample of one trial: that trial's angles are non-finite
    gyr_zero[others[1]] = 0.0  # another trial never turns (no Case 1b) and is never at rest (no Case 1a)
    acc = np.array(batch.thigh_acc)
    acc[others[1]] *= 2.0
    if lengths[short] < batch.valid.shape[1]:
        quat[short, -1] = np.nan  # padding of the third: inert
    batch = dataclasses.replace(batch, thigh_quat=jnp.asarray(quat), thigh_gyr=jnp.asarray(gyr_zero), thigh_acc=jnp.asarray(acc))
    r = kneejax.estimate(batch, cal)
    codes = {k: [bool(x) for x in np.asarray(r.result == getattr(RESULTS, k))] for k in ("successful", "nonfinite", "no_updates")}
    expect = {k: [False] * len(lengths) for k in codes}
    expect["successful"][short] = True
    expect["nonfinite"][others[0]] = True
    expect["no_updates"][others[1]] = True
    assert codes == expect
    assert list(r.status) == [next(k for k in codes if codes[k][i]) for i in range(len(lengths))]


def test_long_recording_codes_match_one_call(one):
    signals, cal = one
    n = signals.valid.shape[0]
    for params, nan in ((Params(max_gap_s=0.05), False), (Params(), True)):
        s = _with_nan(signals, "shank_quat", n - 5) if nan else signals
        whole = kneejax.estimate(s, cal, params, piece=None)
        pieces = kneejax.estimate(s, cal, params, piece=n // 3 + 1)
        assert _code(pieces) == _code(whole) == ("nonfinite" if nan else "long_gap")


def test_no_correction_carries_none_and_is_not_drawn(one, fe_session):
    """--no-correction (Eq. 5): the result's correction is the identity, flagged as not applied, and the
    figure draws no correction angle (the old result carried the interpolated correction it never used)."""
    signals, cal = one
    r = kneejax.estimate(signals, cal, Params(correction="none"))
    assert r.corrected is False and kneejax.estimate(signals, cal).corrected is True
    np.testing.assert_array_equal(np.asarray(r.correction), np.tile([1.0, 0.0, 0.0, 0.0], (signals.valid.shape[0], 1)))
    assert _code(r) == "successful"
    assert _code(kneejax.estimate(signals, cal, Params(correction="none", acc_tol=0.0, tilt_max=0.0, rate_min=1e3, max_gap_s=0.0))) == "successful"
    pytest.importorskip("matplotlib")
    from kneejax.plots import render_figure

    _, s, _ = fe_session
    svg = render_figure(s, r, cal, "svg").decode()
    assert "no correction applied" in svg


# --------------------------------------------------------------------------- the command line reads the codes
def test_cli_reports_long_gap_and_strict_refuses(session_file, tmp_path, capsys):
    out = tmp_path / "a.csv"
    assert main(["estimate", str(session_file[0]), "--out", str(out), "--max-gap", "0.05"]) == 0
    text = capsys.readouterr().out
    assert "warning: the longest stretch without a hinge update exceeds" in text and "> 0.05 s" in text
    assert "--correction tracked follows the frames' drift" in text  # the paper's Case 2 across a long gap: the way out
    out2 = tmp_path / "b.csv"
    assert main(["estimate", str(session_file[0]), "--out", str(out2), "--max-gap", "0.05", "--strict"]) == 2
    assert "--strict" in capsys.readouterr().err and not out2.exists()


def test_cli_refuses_a_nonfinite_code_without_looking_at_the_angles(session_file, tmp_path, capsys, monkeypatch):
    """The command line trusts the estimate's code: a result coded non-finite is refused, nothing written."""
    from kneejax import api, outputs

    real = api.estimate
    for module in (api, outputs):  # the default estimate (api.estimate_default) and a named correction's
        monkeypatch.setattr(module, "estimate", lambda *a, **k: eqx.tree_at(lambda r: r.result, real(*a, **k), RESULTS.nonfinite))
    out = tmp_path / "c.csv"
    assert main(["estimate", str(session_file[0]), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "non-finite" in err and "nothing written" in err and not out.exists()
