"""swingdamp.fit.metrics: the MPC's horizon error told how the disturbance went on (issue 29,
item 4's check of the wind argument)."""

import numpy as np

from swingdamp.control.mpc import MPCSettings, horizon_errors
from swingdamp.fit.dmdc import DMDc
from swingdamp.fit.metrics import horizon_errors_known_disturbance
from swingdamp.fit.signals import Segment


def _segment(d: np.ndarray, n: int = 2000, seed: int = 0) -> tuple[Segment, DMDc]:
    """A known 2-output delay system (the v row driven by u + d), noise-free, and its exact fit."""
    rng = np.random.default_rng(seed)
    A0 = np.array([[0.9, 0.1], [-0.2, 0.8]])
    A1 = np.array([[0.05, -0.02], [0.1, 0.05]])
    B = np.array([0.3, -0.1])
    u = rng.normal(size=(n, 1))
    y = np.zeros((n, 2))
    clean = np.zeros((n, 2))
    for k in range(1, n - 1):
        y[k + 1] = A0 @ y[k] + A1 @ y[k - 1] + B * u[k, 0] + np.array([0.03 * d[k], 0.0])
        clean[k + 1] = A0 @ clean[k] + A1 @ clean[k - 1] + B * u[k, 0]
    z = np.zeros(n)
    fit = DMDc(n_delays=2).fit([Segment(np.arange(n) * 0.03, clean, u, z, z + 1, z, np.full(n, np.nan))])
    return Segment(np.arange(n) * 0.03, y, u, z, z + 1, z, np.full(n, np.nan)), fit


def test_without_a_disturbance_the_known_disturbance_horizon_is_the_mpcs():
    seg, fit = _segment(np.zeros(2000))
    model, s = fit.to_model(0.03), MPCSettings(Np=50)
    plain, known = horizon_errors(model, seg, s), horizon_errors_known_disturbance(model, seg, s)
    assert len(plain) == len(known) > 10
    for a, b in zip(plain, known):
        np.testing.assert_allclose(a[0], b[0], atol=1e-12)  # the first step: the same estimate
    # the model is exact: both predict to within a thousandth of the outputs' spread all along
    assert max(np.mean(plain), np.mean(known)) < 1e-3 * np.std(seg.y)


def test_a_disturbance_that_changes_inside_the_horizon_is_what_the_known_one_removes():
    n = 2000
    d = np.where((np.arange(n) // 150) % 2 == 1, 1.0, -1.0)  # a square wave: steps every 150 ticks
    seg, fit = _segment(d, n)
    model, s = fit.to_model(0.03), MPCSettings(Np=100)
    plain = np.mean([e.mean() for e in horizon_errors(model, seg, s)])
    known = np.mean([e.mean() for e in horizon_errors_known_disturbance(model, seg, s)])
    assert known < 0.5 * plain, (known, plain)
