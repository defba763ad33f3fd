"""MATLAB smoothdata's Gaussian and loess (swingdamp.fit.smoothing) and the thesis's in-sample
protocol that uses them (fit --protocol thesis)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swingdamp.fit.pipeline import fit_logs
from swingdamp.fit.signals import THESIS_TEST_S, IdentificationError, prepare_thesis
from swingdamp.fit.smoothing import gaussian, loess, window_offsets
from swingdamp.logs import read_log
from tests.id_flights import id_flight
from tests.real_data import DATA, needs_real_data


def test_gaussian_reproduces_matlabs_published_example():
    """MathWorks' answer 406563: smoothdata(g, 'gaussian', 5), to the 4 digits it shows."""
    g = np.array([0.27, -0.13, 0.3, -0.1, -0.12, -0.01, -0.21, -0.13, -0.11, -0.05, -0.26, 0.04])
    matlab = [0.1330, 0.0861, 0.0728, -0.0039, -0.0703, -0.0971, -0.1313, -0.1338, -0.1139, -0.1154, -0.1196,
              -0.0715]
    assert np.allclose(gaussian(g, 5), matlab, atol=5e-5)


def test_windows_follow_smoothdatas_convention():
    assert list(window_offsets(5)) == [-2, -1, 0, 1, 2]
    assert list(window_offsets(8)) == [-4, -3, -2, -1, 0, 1, 2, 3]  # even: w/2 before, w/2 - 1 after
    with pytest.raises(ValueError):
        window_offsets(0)


@settings(max_examples=30, deadline=None)
@given(c=st.tuples(st.floats(-5, 5), st.floats(-1, 1), st.floats(-0.05, 0.05)), n=st.integers(30, 120),
       window=st.integers(2, 25))
def test_loess_reproduces_a_quadratic_everywhere_and_both_keep_constants(c, n, window):
    """A local quadratic fit of a quadratic is the quadratic itself, at the ends too."""
    t = np.arange(n, dtype=float)
    q = c[0] + c[1] * t + c[2] * t * t
    assert np.allclose(loess(q, window), q, atol=1e-6 * (1 + np.abs(q).max()))
    k = np.full((n, 2), c[0])
    assert np.allclose(gaussian(k, window), k) and np.allclose(loess(k, window), k)


def test_loess_takes_out_noise_and_keeps_a_swing():
    rng = np.random.default_rng(1)
    t = np.arange(2000) * 0.03
    swing = np.sin(2 * np.pi * 0.5 * t)
    noisy = swing + rng.normal(0, 0.1, len(t))
    out = loess(noisy, 20)
    assert np.std(out - swing) < 0.4 * np.std(noisy - swing)
    assert np.corrcoef(out, swing)[0, 1] > 0.99


def test_the_thesis_protocol_tests_inside_its_training_data():
    log = id_flight(0.2, 1.0)
    data = prepare_thesis([log])
    n_test = int(round(THESIS_TEST_S / data.ts))
    assert data.protocol == "thesis" and len(data.test[0]) == n_test
    assert np.array_equal(data.test[0].t, data.train[0].t[:n_test])  # in sample
    assert data.train_full[0] is data.train[0]  # the final fit: the whole log, once
    _, split = fit_logs([log], "dmdc", q=20, p=30)
    _, thesis = fit_logs([log], "dmdc", q=20, p=30, protocol="thesis")
    assert split.protocol == "split" and thesis.protocol == "thesis"
    assert thesis.nmae != split.nmae
    with pytest.raises(IdentificationError, match="unknown protocol"):
        fit_logs([log], "dmdc", protocol="insample")


@needs_real_data
def test_the_thesis_protocol_on_the_real_2_m_flight_is_at_or_below_the_authors_figure():
    """The author's pipeline gives 0.043 on this flight under its own protocol; ours 0.031."""
    _, s = fit_logs([read_log(DATA / "2021-08-20_02_l-2_mp-0.3-wind-0.5.csv")], "dmdc", protocol="thesis")
    assert s.nmae <= 0.043, s.nmae
