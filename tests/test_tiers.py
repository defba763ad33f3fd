"""The test tiers of tests/conftest.py, on throw-away test files run by pytester: a module's tier
from the table, raised by the helpers its tests reach (also through a fixture and a test-side
helper, and an import inside the test), a tier marker of the test's own winning, two tiers or a
module missing from the table failing collection in one line, each tier's timeout."""

from pathlib import Path

import pytest

import swingdamp.sim.process  # noqa: F401  imported here once: pytester's in-process runs would import numpy again
import tests.id_flights  # noqa: F401
from tests.conftest import TIMEOUT_S

pytest_plugins = ["pytester"]

# the suite's conftest with two modules of its own in the table (named unlike any real test module:
# pytester imports them in this process)
CONFTEST = (Path(__file__).resolve().parent / "conftest.py").read_text() + (
    '\nMODULE_TIERS.update({"test_tiered_unit.py": "unit", "test_tiered_udp.py": "udp"})\n')

TIERED = '''
import pytest
from swingdamp.sim.process import free_udp_port
from tests.id_flights import id_plan


def helper():
    from swingdamp.sim.process import SimProcess
    return SimProcess


@pytest.fixture
def flight():
    from swingdamp.sim.lockstep import run_lockstep
    return run_lockstep


def test_plain():
    assert id_plan().name == "id_test"


def test_through_a_fixture(flight):
    pass


def test_through_a_helper():
    helper()


def test_a_port_only():
    free_udp_port()


@pytest.mark.unit
def test_marked_unit():
    helper()


@pytest.mark.parametrize("x", [1, 2])
def test_parametrized(x):
    from distributed import LocalCluster  # noqa: F401
'''


def tiers(pytester, *args) -> dict[str, str]:
    pytester.makeconftest(CONFTEST)
    result = pytester.runpytest_inprocess("--collect-only", "-q", *args)
    return result, {item.nodeid.split("::")[1]: next(m.name for m in item.iter_markers()
                                                     if m.name in ("unit", "lockstep", "udp", "external"))
                    for item in result.reprec.getcalls("pytest_collection_finish")[0].session.items}


def test_the_tier_is_the_modules_raised_by_the_helpers_a_test_reaches(pytester):
    pytester.makepyfile(test_tiered_unit=TIERED)  # a unit module in the table
    result, got = tiers(pytester)
    assert result.ret == 0, result.stdout.str()
    assert got == {"test_plain": "unit", "test_through_a_fixture": "lockstep", "test_through_a_helper": "udp",
                   "test_a_port_only": "unit", "test_marked_unit": "unit",
                   "test_parametrized[1]": "external", "test_parametrized[2]": "external"}
    pytester.makepyfile(test_tiered_udp=TIERED)  # a udp module: nothing lowers it but a marker
    _, got = tiers(pytester, "test_tiered_udp.py")
    assert got["test_plain"] == "udp" and got["test_marked_unit"] == "unit" and got["test_parametrized[1]"] == "external"


def test_a_module_missing_from_the_table_and_two_tiers_fail_collection_in_one_line(pytester):
    pytester.makepyfile(test_not_in_the_table="def test_x():\n    pass\n")
    pytester.makeconftest(CONFTEST)
    result = pytester.runpytest_inprocess("--collect-only", "-q")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stdout.fnmatch_lines(["*test_not_in_the_table.py has no test tier: add it to MODULE_TIERS in "
                                 "tests/conftest.py (one of unit, lockstep, udp, external)*"])
    pytester.makepyfile(test_not_in_the_table="import pytest\n\n\n@pytest.mark.unit\n@pytest.mark.udp\n"
                                              "def test_x():\n    pass\n")
    result = pytester.runpytest_inprocess("--collect-only", "-q")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stdout.fnmatch_lines(["*test_x is marked with two tiers: ?'udp', 'unit'?*"])


def test_each_tier_gets_its_timeout_unless_the_test_sets_one(pytester):
    pytester.makepyfile(test_tiered_unit=TIERED + '''

@pytest.mark.timeout(7)
def test_own_timeout():
    pass
''')
    pytester.makeconftest(CONFTEST)
    result = pytester.runpytest_inprocess("--collect-only", "-q")
    items = {i.name: i for i in result.reprec.getcalls("pytest_collection_finish")[0].session.items}
    timeout = {name: i.get_closest_marker("timeout").args[0] for name, i in items.items()}
    assert timeout["test_plain"] == TIMEOUT_S["unit"] and timeout["test_through_a_fixture"] == TIMEOUT_S["lockstep"]
    assert timeout["test_parametrized[1]"] == TIMEOUT_S["external"] and timeout["test_own_timeout"] == 7
    assert len(set(TIMEOUT_S.values())) > 2
