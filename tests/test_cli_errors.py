"""Bad input to the command line: one line naming the file or value, exit code 2, never a
traceback (called in-process: an exception would fail the test). Host names that need DNS are
left out: the tests send nothing off this machine."""

import socket

import pytest

from swingdamp.cli import main
from swingdamp.sim.process import ROOT

PLAN = str(ROOT / "flightplans" / "id_only.toml")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "binary.dat").write_bytes(bytes(range(256)) * 8)
    (d / "a_file").write_text("x")
    cut = d / "cut.csv"
    cut.write_text("t,v_n\n0.0,1.0\n0.03,1.0,7\n0.06,1.0\n")
    return d


def cases(d):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    return busy, [
        (["fly", "--plan", PLAN, "--connect", "udpin://192.0.2.1:14540", "--out", str(d / "o")],
         "cannot open udpin://192.0.2.1:14540: Cannot assign requested address"),
        (["fly", "--plan", PLAN, "--connect", f"udpin://127.0.0.1:{port}", "--out", str(d / "o")],
         f"cannot open udpin://127.0.0.1:{port}: Address already in use"),
        (["fly", "--plan", PLAN, "--out", str(d / "a_file")], "a_file: is a file, not a folder"),
        (["fly", "--plan", PLAN, "--out", "/proc/swingdamp"], "--out /proc/swingdamp: cannot write there"),
        (["fly", "--plan", str(d / "binary.dat"), "--out", str(d / "o")], "binary.dat: not a text file"),
        (["fly", "--plan", str(d), "--out", str(d / "o")], "is a directory, not a plan"),
        (["fly", "--plan", PLAN, "--model", str(d / "binary.dat"), "--out", str(d / "o")],
         "binary.dat: not a text file (a swingdamp model file is JSON)"),
        (["fit", str(d)], "is a directory; give the flight log's CSV"),
        (["fit", str(d / "binary.dat")], "binary.dat: not a text file"),
        (["fit", str(d / "cut.csv")], "cut.csv:3: 3 fields where the header has 2"),
        (["sim", "--scenario", str(d / "binary.dat")], "binary.dat: not a text file (a scenario file is TOML)"),
        (["demo", "--plant", "inprocess", "--scenario", str(d / "binary.dat")], "binary.dat: not a text file"),
        (["demo", "--plant", "inprocess", "--payload-mass", "-1"], "--payload-mass: must be > 0, got -1.0"),
    ]


def test_bad_input_gives_one_line_and_exit_code_2(files, capsys):
    busy, table = cases(files)
    try:
        for argv, message in table:
            assert main(argv) == 2, argv
            err = capsys.readouterr().err.strip()
            assert message in err and "Traceback" not in err, (argv, err)
            assert len(err.splitlines()) == 1, (argv, err)
    finally:
        busy.close()
