"""The package's layout as docs/architecture.md states it: one top-level package, the plant never
imported by the product, and no import cycle between the pipeline's folders (issue 27)."""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

import swingdamp

PACKAGE = Path(swingdamp.__file__).resolve().parent
SRC = PACKAGE.parent

# The one import of the plant from the product: the command line's dispatcher, when `swingdamp
# demo`, `campaign` or `sim` runs (cli._plant_command).
ALLOWED_INTO_SIM = {("swingdamp.cli", "swingdamp.sim")}
# Cycles between folders that docs/architecture.md names as exceptions, as (importer, imported).
ALLOWED_BACK_EDGES = {("fit", "control")}  # fit.metrics.horizon_nmae scores by the MPC's own predictor


def _imports() -> list[tuple[str, str, bool]]:
    """(importing module, imported swingdamp module, at module level) for every import in the package."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = ".".join(path.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        top = {id(node) for node in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("swingdamp"):
                names = [node.module] if node.module != "swingdamp" else [f"swingdamp.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.startswith("swingdamp")]
            else:
                continue
            out += [(module, name, id(node) in top) for name in names]
    return out


def _folder(module: str) -> str:
    """The pipeline folder of a module (``swingdamp.fit.dmdc`` -> ``fit``), or the module itself
    for one at the package's root (``swingdamp.logs`` -> ``logs``)."""
    return module.split(".")[1] if module.count(".") else module


def test_only_swingdamp_is_installed():
    tops = sorted(p.name for p in SRC.iterdir() if not p.name.endswith(".egg-info") and p.name != "__pycache__")
    assert tops == ["swingdamp"], f"src/ holds {tops}: the distribution installs one package"
    assert (PACKAGE / "_tomlschema.py").exists() and (PACKAGE / "_mavsign").is_dir()


def test_the_product_never_imports_the_plant():
    bad = sorted({(_importer, imported) for _importer, imported, _top in _imports()
                  if not _importer.startswith("swingdamp.sim") and imported.startswith("swingdamp.sim")
                  and (_importer, imported) not in ALLOWED_INTO_SIM})
    assert not bad, f"product modules importing the plant: {bad}"


def test_no_import_cycle_between_the_pipeline_folders():
    edges = {(_folder(a), _folder(b)) for a, b, _top in _imports()} - ALLOWED_BACK_EDGES
    edges = {(a, b) for a, b in edges if a != b and a != "sim"}  # the plant may import any of the product
    nodes = {n for e in edges for n in e}
    reach = {n: {b for a, b in edges if a == n} for n in nodes}
    for _ in nodes:  # transitive closure (a few dozen nodes)
        for n in nodes:
            reach[n] |= set(itertools.chain.from_iterable(reach[m] for m in reach[n]))
    cycles = sorted(n for n in nodes if n in reach[n])
    assert not cycles, f"folders on an import cycle: {cycles} (edges {sorted(edges)})"


def test_the_documented_exception_is_still_one():
    """If the fit stops importing the MPC's predictor, ALLOWED_BACK_EDGES and the architecture page
    lose their exception."""
    edges = {(_folder(a), _folder(b)) for a, b, _top in _imports()}
    assert ALLOWED_BACK_EDGES <= edges


TS_NAMES = {"ts", "ts_s", "sample_time_s", "Ts"}
# the plan's field (its one default) and the thesis author's own protocol constant
TS_HOMES = {("plan/flight_plan.py", "sample_time_s"), ("fit/thesis.py", "ts_s")}


def test_ts_is_defaulted_in_one_place():
    """No parameter or field named for Ts has a default outside its home (docs/architecture.md,
    Conventions): the plan's ``flight.sample_time_s``; the link, the logs and the fits take it
    from their caller."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                positional = a.posonlyargs + a.args
                defaults = [None] * (len(positional) - len(a.defaults)) + list(a.defaults)
                for arg, default in [*zip(positional, defaults), *zip(a.kwonlyargs, a.kw_defaults)]:
                    if arg.arg in TS_NAMES and default is not None and ast.unparse(default) != "None":
                        found.append(f"{rel}:{node.lineno} {node.name}({arg.arg}={ast.unparse(default)})")
            elif (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id in TS_NAMES
                  and node.value is not None and (rel, node.target.id) not in TS_HOMES):
                found.append(f"{rel}:{node.lineno} {node.target.id} = {ast.unparse(node.value)}")
    assert not found, f"Ts defaulted outside the plan: {found}"
