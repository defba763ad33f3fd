"""Flight logs: our CSV round-trips exactly; the real flights and the ULog import with the
documented sign conventions."""


import numpy as np
import pytest

from swingdamp.logs import COLUMNS, FlightLog, FlightLogWriter, LogFormatError, read_log
from tests.real_data import DATA, needs_real_data

CSVS = sorted(DATA.glob("*.csv"))


@needs_real_data
def test_real_flight_data_is_present():
    """Every flight the data's README lists is there (and nothing it does not list)."""
    listed = {line.split("|")[1].strip() for line in (DATA / "README.md").read_text().splitlines()
              if line.startswith("| ") and line.split("|")[1].strip().endswith((".csv", ".ulg"))}
    assert {p.name for p in CSVS} == {n for n in listed if n.endswith(".csv")} and len(CSVS) >= 3
    assert (DATA / "log_120_no_load_velocity_steps.ulg").exists()


@needs_real_data
@pytest.mark.parametrize("path", CSVS or [DATA / "absent.csv"], ids=lambda p: p.name[:16])
def test_real_flight_csv_imports_with_the_documented_signs(path):
    log = read_log(path)
    raw = np.genfromtxt(path, delimiter=",", names=True, deletechars="")
    assert len(log) == len(raw) > 3000
    assert np.allclose(log["theta_n"], np.radians(raw["angle.y"]))  # theta_N = angle.y
    assert np.allclose(log["theta_e"], -np.radians(raw["angle.x"]))  # theta_E = -angle.x
    assert np.allclose(log["v_n"], raw["vel.x"]) and np.allclose(log["a_n_sp"], raw["acc_sp.x"])
    assert log.ts == pytest.approx(0.03, abs=1e-3)
    assert np.nanmax(np.abs(log["sp_v_n"])) > 0.9  # the North steps are there
    # a north acceleration swings the payload south first: theta_N and a_N anti-correlated
    a = log["a_n_sp"] - np.nanmean(log["a_n_sp"])
    th = log["theta_n"] - np.nanmean(log["theta_n"])
    ok = np.isfinite(a) & np.isfinite(th)
    assert np.corrcoef(a[ok], th[ok])[0, 1] < -0.2


@needs_real_data
def test_ulog_imports_onto_the_ts_grid():
    log = read_log(DATA / "log_120_no_load_velocity_steps.ulg", ts=0.03)
    assert np.allclose(np.diff(log["t"]), 0.03)
    assert len(log) > 2000 and np.nanmax(np.abs(log["v_n"])) > 0.5
    assert np.isfinite(log["a_n_sp"][100:]).all() and np.isfinite(log["yaw"]).all()
    assert np.isnan(log["theta_n"]).all() and log.meta["payload_topic"] is None  # no payload on that flight


def test_our_csv_round_trips_exactly(tmp_path):
    rng = np.random.default_rng(0)
    n = 50
    data = {name: rng.normal(size=n) for name in COLUMNS if name not in ("mode", "stage")}
    data["t"] = np.arange(n) * 0.03
    data["theta_e"][3] = np.nan
    data["v_n"][4] = 1e-300
    data["mode"] = np.array(["OFFBOARD"] * n, dtype=object)
    data["stage"] = np.array(["identification"] * n, dtype=object)
    data["ctl_state_0"] = rng.normal(size=n)  # an extra column
    log = FlightLog(data, {"ts": 0.03, "plan": {"name": "x"}})
    path = log.to_csv(tmp_path / "f.csv")
    back = read_log(path)
    for name, col in data.items():
        if col.dtype == object:
            assert list(back[name]) == list(col)
        else:
            assert np.array_equal(back[name], col, equal_nan=True), name
    assert back.meta["plan"] == {"name": "x"} and back.meta["rows"] == n


def test_writer_flushes_so_a_killed_process_loses_little(tmp_path):
    w = FlightLogWriter(tmp_path / "live.csv", {"ts": 0.03}, flush_every_s=0.0)
    for i in range(10):
        w.append({"t": i * 0.03, "v_n": 1.0, "mode": "OFFBOARD"})
    # not closed: read what is on disk now
    log = read_log(tmp_path / "live.csv")
    assert len(log) == 10 and log.meta["status"].startswith("incomplete")
    w.close("failed: test")
    assert read_log(tmp_path / "live.csv").meta["status"] == "failed: test"


def test_a_cut_last_row_is_dropped(tmp_path):
    w = FlightLogWriter(tmp_path / "cut.csv", {"ts": 0.03})
    for i in range(5):
        w.append({"t": i * 0.03})
    w.close()
    text = (tmp_path / "cut.csv").read_text()
    (tmp_path / "cut.csv").write_text(text[:-40])
    log = read_log(tmp_path / "cut.csv")
    assert len(log) == 4 and log.meta["truncated_rows"] == 1  # dropped, and said so


def test_ts_is_the_headers_else_the_t_columns_spacing(tmp_path):
    """Ts comes from the log's header; a log whose sidecar is gone falls back to the median
    spacing of its t column (no literal Ts anywhere); a writer without Ts in its header refuses."""
    w = FlightLogWriter(tmp_path / "f.csv", {"ts": 0.02})
    for i in range(6):
        w.append({"t": i * 0.05 + (0.001 if i == 3 else 0.0)})
    w.close()
    assert read_log(tmp_path / "f.csv").ts == 0.02
    (tmp_path / "f.json").unlink()
    assert read_log(tmp_path / "f.csv").ts == pytest.approx(0.05)
    with pytest.raises(ValueError, match="needs 'ts'"):
        FlightLogWriter(tmp_path / "g.csv", {"plan": {}})


def test_unknown_files_are_refused(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(LogFormatError, match="unknown CSV header"):
        read_log(f)
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "nope.csv")
    g = tmp_path / "bad.ulg"
    g.write_bytes(b"not a ulog")
    with pytest.raises(LogFormatError, match="not a readable ULog"):
        read_log(g, ts=0.03)
    with pytest.raises(LogFormatError, match="a PX4 ULog has no Ts of ours"):
        read_log(g)
