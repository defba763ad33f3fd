"""The flight plan's path through a mission (issue 27's target: "following the plan object through
a mission, it comes back to a module it already left at most a third as often as today").

Flies one mission in lockstep (the plant in this process; deterministic) under a profiler hook
that notes, for every call of a function (a coroutine's or generator's resumption is not a call) of the product (``swingdamp``, the plant's own modules
``swingdamp.sim.*`` left out) that is handed a flight plan as an argument, the function's module.
With ``--reads``, every read of a field of the plan or of one of its sections (class-level
``__getattribute__`` of the plan's dataclasses, restored after) notes the reading module instead.
Consecutive calls (reads) in one module are one stop; a stop in a module the plan had already left
earlier is a return. Prints the stops in order (``--stops``), then per module its stops, and
last ``plan returns: R in S stops``. The offload worker is a thread in lockstep, so its calls
are traced too.

    .venv/bin/python benchmarks/plan_path.py [--plan flightplans/quick_id_then_damp.toml] [--reads]

Found (December 18, the quick plan, seed 11): by the calls handed the plan, 1 return in 6 stops
(mission -> plan.flight_plan -> flights.identification -> mission (the fit, in the offload
thread) -> design.factory -> flights.damping), the same path as before the src layout
(companion.mission -> plans -> stages.identification -> mission -> control.factory ->
stages.damping: 1 in 6, measured with this script's imports pointed at the old tree). By the
reads, 4018 returns in 4026 stops: the damping loop's safety check reads its limits
(``plan.safety``, a section) every tick, alternating between flights.common and
flights.damping_loop; off the tick, 8 stops in 6 modules. The issue's "54 returns in 74 stops"
was counted another way, which this script does not reproduce.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import inspect
import sys
import tempfile
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package


GENERATOR_FLAGS = inspect.CO_GENERATOR | inspect.CO_COROUTINE | inspect.CO_ASYNC_GENERATOR | inspect.CO_ITERABLE_COROUTINE


def trace_mission(plan_path: Path, seed: int = 11, reads: bool = False) -> list[str]:
    """The modules the plan stops in, in order (consecutive calls in one module are one stop);
    ``reads``: the modules that read a field of the plan or of one of its sections instead."""
    from swingdamp.plan import flight_plan
    from swingdamp.plan.flight_plan import FlightPlan, load_plan
    from swingdamp.sim.lockstep import run_lockstep
    from swingdamp.sim.params import Scenario

    plan = load_plan(plan_path)
    stops: list[str] = []
    lock = threading.Lock()

    fresh: dict = {}  # code object -> f_lasti of a call that starts it (a coroutine's resumptions are calls too)

    def hook(frame, event, arg):
        if event != "call":
            return
        module = frame.f_globals.get("__name__", "")
        if not module.startswith("swingdamp.") or module.startswith("swingdamp.sim"):
            return
        code = frame.f_code
        if code.co_flags & GENERATOR_FLAGS and fresh.setdefault(code, frame.f_lasti) != frame.f_lasti:
            return  # a coroutine or generator resumed, not called
        names = code.co_varnames[:code.co_argcount + code.co_kwonlyargcount]
        local = frame.f_locals
        if any(type(local.get(n)) is FlightPlan for n in names):
            with lock:
                if not stops or stops[-1] != module:
                    stops.append(module)

    def note(module: str) -> None:
        if module.startswith("swingdamp.") and not module.startswith("swingdamp.sim"):
            with lock:
                if not stops or stops[-1] != module:
                    stops.append(module)

    classes = [c for c in vars(flight_plan).values()
               if isinstance(c, type) and dataclasses.is_dataclass(c) and c.__module__ == flight_plan.__name__]
    originals = {c: c.__getattribute__ for c in classes}

    def read(self, name, _get=object.__getattribute__):
        if not name.startswith("__"):
            note(sys._getframe(1).f_globals.get("__name__", ""))
        return _get(self, name)

    with tempfile.TemporaryDirectory() as out:
        if reads:
            for c in classes:
                c.__getattribute__ = read
        else:
            threading.setprofile(hook)
            sys.setprofile(hook)
        try:
            result = run_lockstep(plan, Scenario(seed=seed), Path(out), report=False)
        finally:
            sys.setprofile(None)
            threading.setprofile(None)
            for c, get in originals.items():
                c.__getattribute__ = get
    if result.status.name != "OK":
        raise SystemExit(f"plan_path: the mission did not complete: {result.status_text}")
    return stops


def returns_of(stops: list[str]) -> int:
    """Stops in a module the plan had already left."""
    seen: set[str] = set()
    n = 0
    for m in stops:
        n += m in seen
        seen.add(m)
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plan", type=Path, default=ROOT / "flightplans" / "quick_id_then_damp.toml")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--stops", action="store_true", help="print every stop in order")
    ap.add_argument("--reads", action="store_true", help="follow the reads of the plan's fields (and its "
                                                          "sections') instead of the calls handed the plan")
    args = ap.parse_args()
    stops = trace_mission(args.plan, args.seed, args.reads)
    if args.stops:
        for i, m in enumerate(stops):
            print(f"{i:4d} {m}")
    for m, n in collections.Counter(stops).most_common():
        print(f"{n:4d} stops  {m}")
    print(f"plan returns: {returns_of(stops)} in {len(stops)} stops")
    return 0


if __name__ == "__main__":
    sys.exit(main())
