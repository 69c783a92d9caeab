"""The layer contract and the import cycles of graspmatch.

The layers are written once, as an import-linter ``layers`` contract under
``[tool.importlinter]`` in pyproject.toml (highest layer first); this file runs
that contract on grimp's import graph of graspmatch, function-level imports
included, and checks the same graph for cycles.

graspmatch.native lives in ``native/`` and is mapped onto the package by
``[tool.setuptools.package-dir]``, so a graph of the checkout would not see it.
The checks therefore run on a copy of the sources laid out as installed
(``graspmatch/native/...``), made from that mapping.

The checks are plain functions of a package name (and, for the layers, the
layer list), so that :func:`test_checks_report_a_violation_and_a_cycle` can
run them on a small package built for the purpose and show that they fail.
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import itertools
import shutil
import sys
from pathlib import Path

import grimp
import pytest
from importlinter.api import read_configuration
from importlinter.contracts.layers import LayersContract

if sys.version_info >= (3, 11):
    import tomllib
else:  # pytest brings tomli there
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
PACKAGE = "graspmatch"


@contextlib.contextmanager
def importable_from(path: Path, package: str):
    """Make ``package`` resolve to the copy under ``path`` while the block runs.

    grimp finds a package with importlib, which answers from sys.modules for
    an imported package; its entries are set aside and put back afterwards,
    and so is sys.path.
    """
    saved_path = list(sys.path)
    saved_modules = {name: mod for name, mod in sys.modules.items()
                     if name == package or name.startswith(package + ".")}
    for name in saved_modules:
        del sys.modules[name]
    sys.path.insert(0, str(path))
    importlib.invalidate_caches()
    try:
        yield
    finally:
        sys.path[:] = saved_path
        for name in [n for n in sys.modules if n == package or n.startswith(package + ".")]:
            del sys.modules[name]
        sys.modules.update(saved_modules)
        importlib.invalidate_caches()


def build_graph(package: str, path: Path) -> grimp.ImportGraph:
    """grimp's graph of ``package`` as found under ``path``, lazy imports included."""
    with importable_from(path, package):
        return grimp.build_graph(package, cache_dir=None)


def layer_violations(graph: grimp.ImportGraph, package: str, layers: list[str]) -> list[str]:
    """Imports that break an import-linter layers contract, one line per chain.

    ``layers`` is the contract's list, highest layer first, in import-linter's
    syntax: ``"a : b"`` for siblings that may import each other, ``"a | b"``
    for independent ones, ``"(x)"`` for an optional layer. Each line reads
    ``importer -> imported (line N)``, through the intermediate modules for
    an indirect chain.
    """
    contract = LayersContract(name="layers", session_options={"root_packages": [package]},
                              contract_options={"layers": layers})
    check = contract.check(copy.deepcopy(graph), verbose=False)
    lines = set()
    for dependency in check.metadata["invalid_dependencies"]:
        for route in dependency["routes"]:
            chain = route["chain"]
            lines.add(chain[0]["importer"] + "".join(_link(link) for link in chain))
            for link in [*route["extra_firsts"], *route["extra_lasts"]]:
                lines.add(link["importer"] + _link(link))
    return sorted(lines)


def _link(link) -> str:
    return f" -> {link['imported']} (line {', '.join(str(n) for n in link['line_numbers'])})"


def _line_numbers(graph: grimp.ImportGraph, importer: str, imported: str) -> str:
    details = graph.get_import_details(importer=importer, imported=imported)
    return ", ".join(str(n) for n in sorted({d["line_number"] for d in details}))


def _related(a: str, b: str) -> bool:
    """Whether one of two modules is a package holding the other."""
    return a.startswith(b + ".") or b.startswith(a + ".")


def import_cycles(graph: grimp.ImportGraph) -> list[str]:
    """Cycles in the import graph, each as ``a -> b -> ... -> a``.

    For every import A -> B between two modules of the graph, a chain
    B -> ... -> A back is a cycle. A package's ``__init__`` is part of its
    package: an import between a package and a module inside it (the
    ``__init__`` re-exporting ``graspmatch.x.y``, or ``graspmatch.x.y``
    importing ``graspmatch.x``) is not by itself a cycle, so
    ``graspmatch.x -> graspmatch.x.y -> graspmatch.x`` passes. Those imports
    still carry chains: siblings that meet through their package
    (``x.a -> x.b -> x -> x.a``) are a cycle and are reported.
    """
    found = {}
    modules = sorted(m for m in graph.modules if not graph.is_module_squashed(m))
    for importer in modules:
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            if imported == importer or _related(importer, imported):
                continue
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if back is None:
                continue
            cycle = [importer, *back]  # importer -> imported -> ... -> importer
            ring = cycle[:-1]
            start = ring.index(min(ring))
            key = tuple(ring[start:] + ring[:start])
            if key not in found:
                loop = [*key, key[0]]
                found[key] = key[0] + "".join(
                    f" -> {b} (line {_line_numbers(graph, a, b)})" for a, b in itertools.pairwise(loop))
    return sorted(found.values())


def installed_layout(root: Path, dest: Path) -> Path:
    """Copy the package's .py files under ``dest`` as setuptools installs them.

    ``[tool.setuptools.package-dir]`` of ``root/pyproject.toml`` says where a
    subpackage kept elsewhere (``native/``) goes.
    """
    config = tomllib.loads((root / "pyproject.toml").read_text())
    sources = {PACKAGE: root / PACKAGE}
    sources.update({name: root / folder for name, folder
                    in config["tool"]["setuptools"].get("package-dir", {}).items() if name})
    for name, src in sources.items():
        target = dest.joinpath(*name.split("."))
        for f in src.rglob("*.py"):
            rel = f.relative_to(src)
            if "__pycache__" not in rel.parts:
                (target / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f, target / rel)
    return dest


def pyproject_contract() -> dict:
    """The layers contract of pyproject.toml, as import-linter reads it."""
    config = read_configuration(str(PYPROJECT))
    contracts = [c for c in config["contracts_options"] if c.get("type") == "layers"]
    assert len(contracts) == 1, "pyproject.toml should hold exactly one layers contract"
    return {"root_packages": config["session_options"]["root_packages"], **contracts[0]}


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    return build_graph(PACKAGE, installed_layout(ROOT, tmp_path_factory.mktemp("layout")))


#: the layer order, highest first: the contract pyproject.toml must hold
LAYERS = [
    "graspmatch.cli",
    "graspmatch.bench",
    "graspmatch.viz",
    "graspmatch.sim",
    "graspmatch.engine",
    "graspmatch.learn",
    "graspmatch.library",
    "graspmatch.robots",
    "graspmatch.core",
    ("graspmatch.poses : graspmatch.pointio : graspmatch.depthio : graspmatch.obb : "
     "graspmatch.exceptions : "
     "graspmatch.files : graspmatch.data : graspmatch._runtime : "
     "graspmatch.lazy"),
    "(graspmatch.native)",
]


def test_contract_is_the_layer_order():
    contract = pyproject_contract()
    assert contract["root_packages"] == [PACKAGE]
    assert [" ".join(layer.split()) for layer in contract["layers"]] == LAYERS


def test_graph_sees_native(graph):
    native = [m for m in graph.modules if m.startswith(f"{PACKAGE}.native.")]
    assert native, "graspmatch.native is missing from the graph"
    importers = {m for n in native for m in graph.find_modules_that_directly_import(n)}
    assert importers - set(native), "no module outside graspmatch.native imports it"


def test_layers(graph):
    broken = layer_violations(graph, PACKAGE, pyproject_contract()["layers"])
    assert not broken, "imports that break the layers of pyproject.toml:\n" + "\n".join(broken)


def test_no_import_cycles(graph):
    cycles = import_cycles(graph)
    assert not cycles, "modules that import each other:\n" + "\n".join(cycles)


def write_package(root: Path, files: dict) -> None:
    for rel, text in files.items():
        path = root.joinpath(*rel.split("/"))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


# Layers top -> mid -> low -> (base : leak). low/__init__ re-exports low.a.
TOY = {
    "toy/__init__.py": "",
    "toy/base.py": "from toy.leak import Y\n\nX = Y\n",
    "toy/leak.py": "Y = 1\n",
    "toy/low/__init__.py": "from toy.low.a import A\n",
    "toy/low/a.py": "from toy.base import X\n\nA = X\n",
    "toy/low/b.py": "B = 2\n",
    "toy/mid.py": "from toy.low import A\n\nM = A\n",
    "toy/top.py": "from toy.mid import M\n",
}
TOY_LAYERS = ["toy.top", "toy.mid", "toy.low", "toy.base : toy.leak"]


def test_checks_pass_a_clean_package(tmp_path):
    write_package(tmp_path, TOY)
    toy_graph = build_graph("toy", tmp_path)
    assert layer_violations(toy_graph, "toy", TOY_LAYERS) == []
    assert import_cycles(toy_graph) == []


def test_checks_report_a_violation_and_a_cycle(tmp_path):
    files = dict(TOY)
    # an upward import inside a function: leak is in the lowest layer
    files["toy/leak.py"] = "Y = 1\n\n\ndef f():\n    from toy import low\n    return low\n"
    # two siblings importing each other, one of them inside a function
    files["toy/low/b.py"] = "def g():\n    from toy.low.a import A\n    return A\n"
    files["toy/low/a.py"] = "from toy.base import X\nfrom toy.low import b\n\nA = X\n"
    write_package(tmp_path, files)
    before = (list(sys.path), set(sys.modules))
    toy_graph = build_graph("toy", tmp_path)
    assert (list(sys.path), set(sys.modules)) == before
    assert layer_violations(toy_graph, "toy", TOY_LAYERS) == ["toy.leak -> toy.low (line 5)"]
    assert import_cycles(toy_graph) == [
        ("toy.base -> toy.leak (line 1) -> toy.low (line 5) -> toy.low.a (line 1) "
         "-> toy.base (line 1)"),
        "toy.low.a -> toy.low.b (line 2) -> toy.low.a (line 2)",
    ]


def test_independent_siblings_may_not_import_each_other(tmp_path):
    write_package(tmp_path, TOY)
    toy_graph = build_graph("toy", tmp_path)
    layers = [*TOY_LAYERS[:-1], "toy.base | toy.leak"]
    assert layer_violations(toy_graph, "toy", layers) == ["toy.base -> toy.leak (line 1)"]


def test_package_reexports_are_not_cycles(tmp_path):
    files = dict(TOY)
    # low -> low.a -> low: a module and its own package's __init__
    files["toy/low/a.py"] = "import toy.low\nfrom toy.base import X\n\nA = X\n"
    write_package(tmp_path, files)
    assert import_cycles(build_graph("toy", tmp_path)) == []
    # siblings that meet through their package's __init__ are a cycle
    files["toy/low/b.py"] = "from toy.low import A\n"
    files["toy/low/a.py"] = "from toy.base import X\nfrom toy.low import b\n\nA = X\n"
    write_package(tmp_path, files)
    assert import_cycles(build_graph("toy", tmp_path)) == [
        "toy.low -> toy.low.a (line 1) -> toy.low.b (line 2) -> toy.low (line 1)"]
