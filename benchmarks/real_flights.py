"""The shared real flights, every issue-14 and issue-29 figure in one table.

For each payload flight in ``$SWINGDAMP_REAL_FLIGHTS`` (or ``shared/data/real-flights``):
- 60/40: DMDc on the held-out split (train on the first 60 %, (q, p) on its last quarter, test
  on the last 40 %), the thesis's NMAE (target <= 0.05 with the horizon as the gate: issue 29,
  item 5);
- horizon: the error the MPC sees, its own Kalman estimate predicted over its 166-tick horizon on
  the held-out 40 % (target <= 0.03);
- thesis: DMDc under the thesis author's protocol as his code executes it (``fit --protocol
  thesis``, swingdamp.fit.thesis: his full sweep q = 50:10:120, p = 2..q) beside his code's
  figure (issue 29: its Octave run), per output too; target within 2 %;
- sim-to-real (benchmarks/sim_to_real.py, identification gains): swing correlation (>= 0.9),
  peak swing error (within 10 %), swing frequency error (within 3 %), damping ratio sim / real;
  then the same replays with the ULog's gains on the Honeybee as flown (swingdamp.sim.params.HONEYBEE_AS_FLOWN,
  issue 29 item 2's targets, v NMAE <= 0.03 too).
Then the two-axis flight (``*manual_xy*``, issue 29 item 3): ``fit --axis both``'s figures per
axis, the swing frequency of each (targets: within 3 % of each other, the worse axis's 60/40
NMAE at most 1.5x the better's; why E is worse: src/swingdamp/fit/pipeline.py beside
BOTH_AXES_NMAE_RATIO). Item 5's gate: ``60/40 target 0.05 with the horizon <= 0.03 ...`` per
single-pendulum flight (the gate column: pass when both hold).
Then issue 29 item 4's wind rows (benchmarks/wind_flights.py: the plant's S3 identification flight
calm and with 4 m/s RMS gusts, flown in lockstep and cached; per method today's fit and the
disturbance-aware one, horizon NMAE on each flight's held-out 40 %; target: gusts within 1.5x of
calm). Last lines: ``thesis protocol ratio to the author's code: X`` (ours / his NMAE, the worse of the
two single-pendulum flights), then ``worst 60/40 nmae: X`` over the single-pendulum flights.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from swingdamp.fit.pipeline import fit_logs, fit_both_axes  # noqa: E402
from swingdamp.fit.thesis import author_figure  # noqa: E402
from swingdamp.logs import read_log  # noqa: E402
from swingdamp.sim.params import HONEYBEE_AS_FLOWN, HONEYBEE_ULOG_PX4  # noqa: E402
from sim_to_real import DATA, LEAD_IN_S, figures, flights, replay, single_pendulum  # noqa: E402
from wind_flights import print_wind_rows, wind_figures  # noqa: E402

NMAE_TARGET, HORIZON_GATE = 0.05, 0.03  # issue 29, item 5: the 60/40 target with the horizon as its gate


def replay_targets_met(f: dict) -> bool:
    """Issue 29's replay targets: corr >= 0.9, peak within 10 %, frequency within 3 %, v NMAE <= 0.03."""
    return f["theta_corr"] >= 0.9 and abs(f["peak_error"]) <= 0.10 and abs(f["f_error"]) <= 0.03 \
        and f["v_nmae"] <= 0.03


def print_as_flown_replays(paths: list[Path]) -> None:
    """The single-pendulum replays with the ULog's gains on the Honeybee as flown
    (sim_to_real.py --params-from log_120_no_load_velocity_steps.ulg --vehicle as-flown)."""
    met = 0
    singles = [p for p in paths if single_pendulum(p) and not two_axis(p)]
    for path in singles:
        f = figures(replay(path, HONEYBEE_ULOG_PX4, LEAD_IN_S, HONEYBEE_AS_FLOWN))
        met += replay_targets_met(f)
        print(f"replay, ULog gains, Honeybee as flown: {path.name[:36]} corr {f['theta_corr']:.2f}, peak "
              f"{f['peak_error']:+.0%}, frequency {f['f_error']:+.1%}, v nmae {f['v_nmae']:.3f}", flush=True)
    print(f"replay targets (corr >= 0.9, peak within 10 %, frequency within 3 %, v nmae <= 0.03) with the ULog's gains "
          f"on the Honeybee as flown: met on {met} of {len(singles)} single-pendulum flights")


def two_axis(path: Path) -> bool:
    return "manual_xy" in path.name


def gate(split) -> str:
    """pass or fail: a FitSummary's 60/40 NMAE against its target, its horizon NMAE as the gate."""
    horizon = split.horizon_nmae if split.horizon_nmae is not None else float("inf")
    ok = split.nmae <= NMAE_TARGET and horizon <= HORIZON_GATE
    return "pass" if ok else "fail"


def main() -> None:
    paths = flights()
    if not paths:
        sys.exit(f"real_flights: no real flights in {DATA} (they come from the thesis author's public flight logs, "
                 f"not shipped; set SWINGDAMP_REAL_FLIGHTS)")
    print(f"{'flight':40} {'60/40':>6} {'(q,p)':>8} {'horizon':>7} {'gate':>4} {'thesis':>7} {'(q,p)':>9} "
          f"{'author':>6} {'ratio':>5} {'corr':>5} {'peak':>5} {'freq':>6} {'zeta sim/real':>14}")
    worst, worst_ratio, per_output, gates = 0.0, 0.0, [], []
    t0 = time.perf_counter()
    for path in (p for p in paths if not two_axis(p)):
        log = read_log(path)
        _, split = fit_logs([log], "dmdc")
        _, thesis = fit_logs([log], "dmdc", protocol="thesis")
        f = figures(replay(path))
        author = author_figure(path.name)
        ratio = thesis.nmae / author["nmae"] if author else None
        if single_pendulum(path):
            worst = max(worst, split.nmae)
            gates.append((path.name, split))
        if ratio is not None:
            worst_ratio = max(worst_ratio, ratio)
            per_output.append((path.name, thesis, author))
        theirs = f"{author['nmae']:.4f}" if author else "-"
        ratio_s = f"{ratio:.3f}" if ratio else "-"
        print(f"{path.name[:40]:40} {split.nmae:6.4f} {str((split.q, split.p)):>8} "
              f"{split.horizon_nmae:7.4f} {gate(split):>4} {thesis.nmae:7.4f} "
              f"{str((thesis.q, thesis.p)):>9} {theirs:>6} {ratio_s:>5} "
              f"{f['theta_corr']:5.2f} {f['peak_error']:+5.0%} "
              f"{f['f_error']:+6.1%} {f['zeta'][0]:6.4f}/{f['zeta'][1]:.4f}", flush=True)
    for name, ours, author in per_output:
        (v, a), (av, aa) = ours.nmae_outputs, author["nmae_outputs"]
        print(f"thesis protocol {name[:32]}: ours {ours.nmae:.4f} at {(ours.q, ours.p)} (velocity {v:.4f}, "
              f"angle {a:.4f}); author's code {author['nmae']:.4f} at {(author['q'], author['p'])} ({av:.4f} / "
              f"{aa:.4f}); ratios {ours.nmae / author['nmae']:.3f} ({v / av:.3f} / {a / aa:.3f})")
    for path in (p for p in paths if two_axis(p)):
        _, both = fit_both_axes([read_log(path)], "dmdc")
        for axis, s in both.axes.items():
            per = ", ".join(f"{x:.4f}" for x in s.nmae_outputs)
            horizon = s.horizon_nmae if s.horizon_nmae is not None else float("nan")
            print(f"two-axis {path.name[:32]} {axis}: 60/40 {s.nmae:.4f} ({per}) at {(s.q, s.p)}, horizon "
                  f"{horizon:.4f}, gate {gate(s)}, swing {s.swing_frequency_hz:.3f} Hz "
                  f"(zeta {s.swing_damping_ratio:.3f})")
        c = both.comparison
        print(f"two-axis {path.name[:32]}: swing frequencies {c['swing_frequency_difference']:.1%} apart "
              f"(target <= 3 %), worse/better 60/40 nmae {c['nmae_ratio']:.2f} ({c['worse_axis']} worse; "
              f"target <= 1.5)")
    passed = [name for name, split in gates if gate(split) == "pass"]
    print(f"60/40 target {NMAE_TARGET} with the horizon <= {HORIZON_GATE} as its gate (issue 29, item 5): "
          f"{len(passed)} of {len(gates)} single-pendulum flights pass"
          + "".join(f"; {name[:32]} nmae {split.nmae:.4f}, horizon {split.horizon_nmae:.4f}"
                    for name, split in gates))
    print_as_flown_replays(paths)
    print(f"{len(paths)} flights in {time.perf_counter() - t0:.0f} s")
    print_wind_rows(wind_figures())
    print(f"thesis protocol ratio to the author's code: {worst_ratio:.4f}")
    print(f"worst 60/40 nmae: {worst:.4f}")


if __name__ == "__main__":
    main()
