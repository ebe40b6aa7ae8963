"""The main job: Tables 1-2 from simulated sessions (short ones here; the CLI runs 4 x 50)."""

import json

import numpy as np
import pytest

from kneejax import evaluation as reproduce
from kneejax.cli import main


@pytest.fixture(scope="module")
def results(fe_session, combined_session):
    return {
        "pure_fe": reproduce.evaluate_session(fe_session[1], calibration=fe_session[2]),
        "combined": reproduce.evaluate_session(combined_session[1], calibration=combined_session[2]),
    }


def test_tables_meet_the_paper_and_eq5_is_far_worse(results):
    for mv, r in results.items():
        c = r["corrected"].as_dict()
        u = r["uncorrected"].as_dict()
        for ax in reproduce.EXERCISED[mv]:
            assert c[ax]["rms"] < 4.0 and c[ax]["r"] >= 0.94, (mv, ax, c[ax])
            assert abs(c[ax]["slope"] - 1) < 0.05
            assert u[ax]["rms"] > 3 * c[ax]["rms"]
    fe = results["pure_fe"]["corrected"].as_dict()
    assert fe["IE"]["r"] is None or np.isfinite(fe["IE"]["r"])  # constant truth: r undefined -> None


def test_tables_text_and_json(results):
    text = reproduce.format_tables(results)
    assert "Table 1" in text and "Table 2" in text and "(3.90)" in text and "(2.48)" in text
    js = reproduce.results_json(results)
    assert set(js["pure_fe"]["FE"]) == {"rom", "rms", "r", "slope", "b"}
    assert set(js["uncorrected"]) == {"pure_fe", "combined"}
    json.dumps(js)  # serialisable (None for undefined values)


def test_figures(results, fe_session, combined_session, tmp_path):
    pytest.importorskip("matplotlib")
    from kneejax.figures import write_figures

    sessions = {"pure_fe": fe_session[1], "combined": combined_session[1]}
    paths = write_figures(sessions, results, tmp_path)
    names = {p.split("/")[-1] for p in paths}
    assert {"fig3_yaw_and_criteria.png", "fig4_errors_pure_fe.png", "fig7_errors_combined.png", "fig8_fe_estimate_vs_truth.png"} <= names
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)


def test_cli_missing_data_dir(tmp_path, capsys):
    assert main(["reproduce", "--data", str(tmp_path)]) == 2
    assert "pure_fe.npz" in capsys.readouterr().err
