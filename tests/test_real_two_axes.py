"""Both axes on the real two-axis flight (issue 29, item 3; ``fit --axis both``): one cable, so one
swing frequency on North and East, fits of comparable error, and the angles' frame and sign right.

Targets (issue 29): the axes' swing frequencies within 3 %, the worse axis's NMAE at most 1.5x the
better's. Measured (benchmarks/real_flights.py, searched (q, p)): 0.4864 / 0.4864 Hz, NMAE N 0.138,
E 0.171. The test fits one (q, p) on both axes (20, 12: North's searched pair) to stay short.
"""

import pytest

from swingdamp.fit.pipeline import BOTH_AXES_FREQUENCY_TOLERANCE, BOTH_AXES_NMAE_RATIO, fit_both_axes
from swingdamp.logs import read_log
from tests.real_data import DATA, needs_real_data

TWO_AXIS = DATA / "2021-08-12_05_manual_xy_vel_steps_2mps.csv"


@needs_real_data
@pytest.mark.skipif(not TWO_AXIS.exists(), reason=f"the two-axis real flight is not in {DATA}")
def test_both_axes_swing_alike_and_fit_alike():
    models, s = fit_both_axes([read_log(TWO_AXIS)], "dmdc", q=20, p=12)
    assert set(models) == {"N", "E"} and models["N"].axis == "N" and models["E"].axis == "E"
    c = s.comparison
    assert c["swing_frequency_difference"] <= BOTH_AXES_FREQUENCY_TOLERANCE
    assert 0.45 <= s.axes["N"].swing_frequency_hz <= 0.52  # about 1 m of effective pendulum
    assert c["nmae_ratio"] <= BOTH_AXES_NMAE_RATIO, (s.axes["N"].nmae, s.axes["E"].nmae)
    # each angle answers its own axis's acceleration with a positive gain (the sign) and barely the
    # other axis's (the frame: under 3 degrees of rotation from NED); the scales agree within 10 %
    (k_nn, k_ne), (k_en, k_ee) = c["swing_gains"]
    assert k_nn > 0 and k_ee > 0
    assert all(abs(r) < 3.0 for r in c["frame_rotation_deg"]), c["frame_rotation_deg"]
    assert abs(c["swing_gain_ratio_e_to_n"] - 1.0) < 0.10
