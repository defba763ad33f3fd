"""Identification speed (issue 5 targets: DMDc fit <= 20 ms, (q, p) search <= 10 s,
grey-box <= 5 s). Data: a lockstep identification flight of the plant of about 200 s (default noise).
Each timing is the median of repeated runs; last line ``grey-box fit s: X``."""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from swingdamp.fit.dmdc import DMDc  # noqa: E402
from swingdamp.fit.greybox import fit_greybox  # noqa: E402
from swingdamp.fit.havok import HAVOK  # noqa: E402
from swingdamp.fit.search import search  # noqa: E402
from swingdamp.fit.signals import prepare  # noqa: E402
from swingdamp.fit.whitebox import fit_whitebox  # noqa: E402
from tests.id_flights import id_flight  # noqa: E402


def timed(fn, repeat):
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main() -> None:
    log = id_flight(0.3, 2.0, seed=7, count=36)
    data = prepare([log], "N")
    full = prepare([log], "N", train_fraction=0.999).train_full  # all 200 s
    print(f"data: {log['t'][-1]:.0f} s of flight, {len(log)} samples at Ts = 0.03 s")
    t_dmdc = timed(lambda: DMDc(10, None).fit(full), 21)
    print(f"DMDc fit (q = 10, full rank, {sum(len(s) for s in full)} samples) ms: {t_dmdc * 1e3:.2f}")
    t_havok = timed(lambda: HAVOK(10, 15).fit(full), 21)
    print(f"HAVOK fit (q = 10, p = 15) ms: {t_havok * 1e3:.2f}")
    t_search = timed(lambda: search(data, "dmdc"), 3)
    res = search(data, "dmdc")
    print(f"(q, p) search over {len(res.table)} pairs s: {t_search:.2f} (chose q = {res.q}, p = {res.p})")
    _, start = fit_whitebox(data, velocity_gains=(1.5, 0.3, 0.2))
    t_grey = timed(lambda: fit_greybox(data, start), 3)
    print(f"grey-box fit s: {t_grey:.2f}")


if __name__ == "__main__":
    main()
