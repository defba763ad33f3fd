"""The test tiers (issue 27, item 6) and the suite's shared settings.

Every test gets exactly one tier, as a marker, at collection:

- ``unit``: pure numerics, parsing and protocol logic; no flight of the plant.
- ``lockstep``: the plant flown in this process (or a child) in lockstep: deterministic, CPU-bound.
- ``udp``: real sockets paced by the wall clock (``python -m swingdamp.sim`` at a speed factor, TCP/serial
  links, a WebSocket client): load-sensitive, run one at a time.
- ``external``: a program we did not write: PX4 SITL, a Dask cluster, the mosquitto broker,
  headless Chromium, MAVSDK's server, ArduPilot, the slow-machine confinement.

The tier is the highest of: the module's tier in :data:`MODULE_TIERS` (a module missing there
fails collection), the tiers of the helpers the test reaches (:data:`HELPER_TIERS`: looked up
in its code, its fixtures' and the test-side helper functions they call), and a test's own
tier marker, which wins outright (as does an entry of :data:`TEST_TIERS`). Select with
``-m unit`` etc. (``make test-fast``, ``make test-udp``, ...); each tier has its own timeout
(:data:`TIMEOUT_S`) unless the test sets one.
"""

import dis
import functools
import importlib
import inspect
import os
import shutil
import sys
import tempfile
import time
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
for _path in (ROOT, ROOT / "src"):  # tests/ as a package, and this checkout's swingdamp before any other
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from hypothesis import settings  # noqa: E402

# These machines are noisy, and some properties call numba kernels whose first call loads the
# compiled code: per-example deadlines would make such tests flaky without finding anything.
settings.register_profile("swingdamp", deadline=None)
settings.load_profile("swingdamp")

TIERS = ("unit", "lockstep", "udp", "external")

# Per-test timeout (s) of each tier, set-up (module fixtures) included, for a slow 2-core machine
# with other work on it: under a load of 10 on this 2-core machine the longest unit test took 30 s,
# the longest lockstep set-up 1010 s (test_payloads' eleven missions, six since), udp and external 240 s.
TIMEOUT_S = {"unit": 120, "lockstep": 1800, "udp": 600, "external": 900}

# The tier of every test module's tests, before what their helpers say.
MODULE_TIERS = {
    "test_autopilot.py": "lockstep",
    "test_campaign.py": "lockstep",
    "test_cascade.py": "unit",
    "test_cli_errors.py": "unit",
    "test_codec_skip.py": "unit",
    "test_control.py": "unit",
    "test_controller_failure.py": "lockstep",
    "test_damping_flight.py": "lockstep",
    "test_damping_loop.py": "unit",
    "test_events.py": "unit",
    "test_demo.py": "udp",
    "test_double_pendulum.py": "unit",
    "test_dynamics.py": "unit",
    "test_endpoint_udp.py": "udp",
    "test_faults.py": "unit",
    "test_horizon_metrics.py": "unit",
    "test_ident.py": "unit",
    "test_identification_flight.py": "udp",
    "test_link_session.py": "unit",
    "test_links.py": "unit",
    "test_live_view.py": "unit",
    "test_lockstep.py": "lockstep",
    "test_logs.py": "unit",
    "test_mavsdk_client.py": "external",
    "test_min_time.py": "unit",
    "test_mpc_speed_equivalence.py": "unit",
    "test_mpc_preview.py": "unit",
    "test_mqtt.py": "unit",
    "test_payloads.py": "lockstep",
    "test_physical_limit.py": "unit",
    "test_pilot_events.py": "unit",
    "test_plans.py": "unit",
    "test_px4_protocol.py": "unit",
    "test_px4_sitl.py": "unit",
    "test_qp.py": "unit",
    "test_real_two_axes.py": "unit",
    "test_realtime.py": "unit",
    "test_reidentification.py": "lockstep",
    "test_report.py": "lockstep",
    "test_scenario.py": "unit",
    "test_sensorless.py": "unit",
    "test_session.py": "unit",
    "test_setpoint_path.py": "unit",
    "test_shaping.py": "unit",
    "test_signing.py": "unit",
    "test_sim_cli.py": "unit",
    "test_sim_to_real.py": "lockstep",
    "test_slow_machine.py": "external",
    "test_smoothing.py": "unit",
    "test_swing_scaling.py": "unit",
    "test_takeover.py": "unit",
    "test_takeover_flights.py": "lockstep",
    "test_thesis_protocol.py": "unit",
    "test_tiers.py": "unit",
    "test_layout.py": "unit",
    "test_two_axes.py": "lockstep",
    "test_typed_results.py": "unit",
    "test_ulog_params.py": "unit",
}

# What a helper means for the test that reaches it: "module.name" as the test imports it (at
# module level or inside a function), or its defining module's; a class counts for its subclasses.
HELPER_TIERS = {
    # the plant in this process, flown
    "swingdamp.sim.lockstep.run_lockstep": "lockstep",
    "swingdamp.sim.lockstep.lockstep_vehicle": "lockstep",
    "swingdamp.sim.lockstep.LockstepVehicle": "lockstep",
    "swingdamp.sim.campaign.run_point": "lockstep",
    "swingdamp.sim.campaign.run_campaign": "lockstep",
    "swingdamp.sim.plant.Plant": "lockstep",
    "tests.id_flights.id_flight": "lockstep",
    "tests.plant_helpers.hover": "lockstep",
    # real sockets against the wall clock
    "swingdamp.sim.process.PlantProcess": "udp",
    "swingdamp.sim.endpoint.SimEndpoint": "udp",
    "swingdamp.sim.px4_sitl.serve_px4": "udp",
    "swingdamp.link.transports.open_link": "udp",
    "swingdamp.link.transports.UdpLink": "udp",
    "swingdamp.link.transports.StreamLink": "udp",
    "tests.sim_process.MavClient": "udp",
    "tests.link_plant.TcpProxy": "udp",
    "tests.foxglove_client.FoxgloveClient": "udp",
    # programs we did not write
    "tests.mqtt_broker.Broker": "external",
    "tests.slow_machine.fly_confined": "external",
    "mavsdk.asyncio.Mavsdk": "external",
    "distributed.LocalCluster": "external",
    "playwright.sync_api.sync_playwright": "external",
    "swingdamp.sim.px4_sitl.start_px4": "external",
}

# Tests whose tier their module and helpers do not tell: "module::test name" -> tier (final).
TEST_TIERS = {
    "test_links.py::test_sim_cli_links_and_their_errors": "udp",  # `python -m swingdamp.sim` for a fraction of a second
    "test_sim_cli.py::test_swingdamp_sim_is_the_same_command": "udp",
    "test_px4_sitl.py::test_real_px4_a_ground_stations_hold_is_a_takeover": "external",  # starts PX4 itself
}


def _names(obj, imported_as: str | None = None) -> set[str]:
    """The dotted names ``obj`` goes by: as imported, and where it (or a base class) is defined."""
    out = {imported_as} if imported_as else set()
    for o in (inspect.getmro(obj) if inspect.isclass(obj) else (obj,)):
        module, name = getattr(o, "__module__", None), getattr(o, "__qualname__", None)
        if isinstance(module, str) and isinstance(name, str):
            out.add(f"{module}.{name}")
    return out


@functools.lru_cache(maxsize=None)
def _imports(code: types.CodeType) -> list[tuple[str, str]]:
    """(module, name) of each ``from module import name`` inside ``code`` (not nested code); once
    per code object, not once for each of the tests that reach it (0.4 of the collection's 7.5 s
    of CPU here)."""
    out, module = [], None
    for ins in dis.get_instructions(code):
        if ins.opname == "IMPORT_NAME":
            module = ins.argval
        elif ins.opname == "IMPORT_FROM" and module:
            out.append((module, ins.argval))
    return out


def _module(name: str):
    """The module a function-level import names, imported now if it is ours (the tier of a test
    must not depend on which other test files were collected before it: a class is known by its
    bases only once its module is loaded); None for another package's module not loaded."""
    if name not in sys.modules and name.split(".")[0] in ("swingdamp", "tests"):
        try:
            importlib.import_module(name)
        except ImportError:
            return None
    return sys.modules.get(name)


def _reached(func, seen: set) -> set[str]:
    """The names of HELPER_TIERS that ``func`` reaches: what its code (and nested code) names or
    imports, and recursively the test-side functions and classes among them (of its own module
    or of ``tests.*``)."""
    found: set[str] = set()
    func = inspect.unwrap(func)
    code = getattr(func, "__code__", None)
    if code is None or code in seen:
        return found
    seen.add(code)
    glb = getattr(func, "__globals__", {})
    stack = [code]
    while stack:
        c = stack.pop()
        stack += [k for k in c.co_consts if isinstance(k, types.CodeType)]
        objs = [(glb[name], None) for name in c.co_names if name in glb]
        objs += [(getattr(_module(m), n, None), f"{m}.{n}") for m, n in _imports(c)]
        for obj, imported_as in objs:
            names = _names(obj, imported_as) if obj is not None else {imported_as} - {None}
            found |= names & HELPER_TIERS.keys()
            module = getattr(obj, "__module__", None) or ""
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and (module == glb.get("__name__")
                                                                      or module.startswith("tests.")):
                members = [obj] if inspect.isfunction(obj) else [m for m in vars(obj).values() if inspect.isfunction(m)]
                for m in members:
                    found |= _reached(m, seen)
    return found


class NoTier(Exception):
    """A test with no tier, or with two."""


def tier_of(item) -> tuple[str, str]:
    """(tier, why) of a collected test; raises :class:`NoTier` when it has none or two."""
    path = Path(str(item.fspath))
    key = f"{path.name}::{item.originalname}"
    own = [m.name for m in item.iter_markers() if m.name in TIERS]
    if len(set(own)) > 1:
        raise NoTier(f"{item.nodeid} is marked with two tiers: {sorted(set(own))}")
    if own:
        return own[0], "its marker"
    if key in TEST_TIERS:
        return TEST_TIERS[key], "TEST_TIERS"
    if path.name not in MODULE_TIERS:
        raise NoTier(f"{path.name} has no test tier: add it to MODULE_TIERS in tests/conftest.py "
                                f"(one of {', '.join(TIERS)})")
    tier, why = MODULE_TIERS[path.name], "its module"
    seen: set = set()
    helpers = _reached(item.function, seen) if hasattr(item, "function") else set()
    info = getattr(item, "_fixtureinfo", None)
    for name in (item.fixturenames if info is not None else ()):
        for fdef in info.name2fixturedefs.get(name, ()):
            helpers |= _reached(fdef.func, seen)
    for h in helpers:
        if TIERS.index(HELPER_TIERS[h]) > TIERS.index(tier):
            tier, why = HELPER_TIERS[h], h
    return tier, why


def pytest_configure(config):
    for tier in TIERS:  # registered in pyproject.toml; a conftest without it still knows them
        config.addinivalue_line("markers", f"{tier}: test tier (tests/conftest.py)")
    if not hasattr(config, "workerinput") and "SWINGDAMP_ID_FLIGHTS" not in os.environ:
        # one folder of identification flights for the session, shared by its xdist workers
        # (tests/id_flights.py), which inherit the environment
        config._id_flights = os.environ["SWINGDAMP_ID_FLIGHTS"] = tempfile.mkdtemp(prefix="swingdamp-id-flights-")


def pytest_unconfigure(config):
    folder = getattr(config, "_id_flights", None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
        os.environ.pop("SWINGDAMP_ID_FLIGHTS", None)


def pytest_collection_modifyitems(config, items):
    for item in items:
        try:
            tier, why = tier_of(item)
        except NoTier as exc:
            if hasattr(config, "workerinput"):  # an xdist worker: its exit reason is not shown, say it here
                sys.__stderr__.write(f"test tiers: {exc}\n")
            pytest.exit(f"test tiers: {exc}", returncode=pytest.ExitCode.USAGE_ERROR)
        item.user_properties.append(("tier", tier))
        item.user_properties.append(("tier_from", why))
        if not any(m.name in TIERS for m in item.iter_markers()):
            item.add_marker(getattr(pytest.mark, tier))
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(TIMEOUT_S[tier]))


def pytest_report_collectionfinish(config, start_path, items):
    counts = {t: 0 for t in TIERS}
    for item in items:
        tier = dict(item.user_properties).get("tier")
        if tier is not None:  # none when the collection was stopped for a test without one
            counts[tier] += 1
    return "tiers: " + ", ".join(f"{t} {n}" for t, n in counts.items())


# With $SWINGDAMP_TEST_CPU set to a file, every test's CPU seconds (this process's, and those of
# the children it waited for: plants, companions, workers) and wall seconds, set-up and
# tear-down included, are appended to it, one tab-separated line per test (nodeid, tier, cpu,
# wall); every xdist worker appends to the same file. CPU time does not depend on the machine's
# load the way --durations does: benchmarks/suite_time.py --cpu sums it per tier and names the
# dearest tests.
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    path = os.environ.get("SWINGDAMP_TEST_CPU")
    if not path:
        yield
        return
    t0, w0 = os.times(), time.perf_counter()
    yield
    t1, w1 = os.times(), time.perf_counter()
    cpu = sum(t1[:4]) - sum(t0[:4])
    line = f"{item.nodeid}\t{dict(item.user_properties).get('tier', '?')}\t{cpu:.3f}\t{w1 - w0:.3f}\n"
    with open(path, "a") as f:  # one write per line: the workers' lines do not interleave
        f.write(line)
