"""The thesis author's protocol (swingdamp.fit.thesis, ``fit --protocol thesis``) against his own
code's figures on the real flights, and its parts against independent computations.

Reference: his pipeline (esl-sun/Quad_Sim-Murray-Louw, system_id/, HEAD f669ae4) run in GNU Octave
(issue 29): l = 1 m 0.0506 at (q 100, p 25), per output 0.0727 / 0.0286; l = 2 m 0.0308 at
(q 120, p 29), 0.0315 / 0.0302. Tolerance 2 % (issue 29's target); we land within 0.1 %.
The full sweep (q 50..120, p 2..q, 30 s a flight here) runs in benchmarks/real_flights.py; the
tests fit at his (q, p) and sweep p at his q.
"""

import numpy as np
import pytest

from swingdamp.fit import thesis
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.fit.signals import IdentificationError, Segment, prepare_thesis
from swingdamp.logs import read_log
from tests.real_data import DATA, needs_real_data

FLIGHTS = {"l1": "2021-08-20_03_l-1_mp-0.2_wind-0.5.csv", "l2": "2021-08-20_02_l-2_mp-0.3-wind-0.5.csv"}
TOLERANCE = 0.02


@needs_real_data
@pytest.mark.parametrize("name", FLIGHTS.values(), ids=FLIGHTS.keys())
def test_the_thesis_protocol_reproduces_the_authors_figures(name):
    ref = thesis.author_figure(name)
    log = read_log(DATA / name)
    model, s = fit_logs([log], "dmdc", q=ref["q"], p=ref["p"], protocol="thesis")
    assert s.nmae == pytest.approx(ref["nmae"], rel=TOLERANCE)
    assert s.nmae_outputs == pytest.approx(ref["nmae_outputs"], rel=TOLERANCE)
    # the model handed back in SI predicts what the fit in his units did
    score, _ = thesis.model_nmae(model, prepare_thesis([log]).thesis)
    assert score == pytest.approx(s.nmae, rel=1e-9)
    options = s.protocol_options
    assert options["train_s"] == 120.0 and options["output_window"] == 20 and options["input_window"] == 8
    assert "deg" in options["angle_unit"] and "full record" in options["input_offset"]


@needs_real_data
@pytest.mark.parametrize("name", FLIGHTS.values(), ids=FLIGHTS.keys())
def test_sweeping_the_rank_at_his_delays_finds_his_rank(name):
    ref = thesis.author_figure(name)
    data = prepare_thesis([read_log(DATA / name)]).thesis
    result = thesis.sweep(data, qs=[ref["q"]])
    assert (result.q, result.p) == (ref["q"], ref["p"])
    assert len(result.table) == ref["q"] - 1  # p = 2..q
    assert result.nmae == pytest.approx(ref["nmae"], rel=TOLERANCE)


@needs_real_data
def test_the_data_are_prepared_as_his_code_prepares_them():
    log = read_log(DATA / FLIGHTS["l1"])
    d = prepare_thesis([log]).thesis
    assert len(d.y_train) == 4000 and len(d.y_test) == 1667  # floor(120 / 0.03); 0:0.03:50
    assert np.array_equal(d.y_test, d.y_train[:1667])  # the test lies inside the training data
    assert abs(d.u_test.mean()) > 1e-3  # the offset is the whole record's, not the test's
    assert d.y_train[:, 0].mean() != pytest.approx(0.0, abs=1e-3)  # the velocity is not mean-removed
    assert np.ptp(d.y_train[:, 1]) > 5.0  # degrees
    assert np.all(d.weight <= 1.0 / np.ptp(d.y_train, axis=0))  # the normaliser is the whole record's range
    with pytest.raises(IdentificationError, match="one log at a time"):
        prepare_thesis([log, log])


def test_the_rank_path_is_y2_times_the_pseudo_inverse_of_each_truncation():
    rng = np.random.default_rng(3)
    omega, y2 = rng.normal(size=(9, 300)), rng.normal(size=(2, 300))
    U, s, Vt = np.linalg.svd(omega, full_matrices=False)
    path = thesis.rank_path(omega, y2, [2, 5, 9])
    for AB, p in zip(path, [2, 5, 9]):
        assert np.allclose(AB, y2 @ np.linalg.pinv(U[:, :p] * s[:p] @ Vt[:p]))
    with pytest.raises(IdentificationError):
        thesis.rank_path(omega, y2, [10])


def test_the_runs_start_where_his_run_model_starts_them():
    # MATLAB: q + (1:floor((N_test - run.N - q)/run.number):...), 1-based
    q = 100
    interval = (1667 - 666 - q) // 10
    assert list(thesis.run_starts(1667, q)) == [q + 1 + j * interval - 1 for j in range(10)]


def test_the_free_runs_of_all_ranks_at_once_equal_one_model_simulated_in_si():
    """free_run_nmae (batched, in his units) against LinearModel.simulate of to_model's SI model."""
    rng = np.random.default_rng(7)
    n, q = 2200, 3
    t = np.arange(n) * 0.03
    u = np.sign(np.sin(2 * np.pi * t / 9.0)) + 0.05 * rng.normal(size=n)
    v, th, w = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n - 1):  # a damped pendulum under an accelerating vehicle
        v[k + 1] = v[k] + 0.03 * (u[k] - 0.3 * v[k])
        w[k + 1] = w[k] + 0.03 * (-9.0 * th[k] - 0.2 * w[k] - u[k] / 1.0)
        th[k + 1] = th[k] + 0.03 * w[k + 1]
    seg = Segment(t, np.column_stack([v, th + 0.01 * rng.normal(size=n)]), u.reshape(-1, 1),
                  *([np.full(n, np.nan)] * 4))
    protocol = thesis.ThesisProtocol(qs=(q,))
    data = thesis.prepare(seg, protocol)
    ranks = [3, 5, 7]
    per = thesis.free_run_nmae(thesis.rank_path(*thesis.regressors(data, q), ranks), data, q)
    for p, e in zip(ranks, per):
        model = thesis.to_model(thesis.fit(data, q, p), data, q, p)
        assert isinstance(model, LinearModel) and model.kind is ModelKind.DELAY
        score, e_si = thesis.model_nmae(model, data)
        assert np.allclose(e_si, e, rtol=1e-7)
    best = thesis.sweep(data)
    assert best.nmae == pytest.approx(min(r[2] for r in best.table))
