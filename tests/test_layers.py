"""The import rules of docs/architecture.md, read from that page and checked against the code.

The layer table ("## Layers": layer, rooms, may import) is parsed from the doc itself, so the
doc and this check cannot drift apart. Besides the table, the doc states three rules checked
here: no import circle between modules; a builder (``data_pipelines/<name>/``) imports no other
builder; code outside ``data_pipelines/`` reaches a builder only through its tfds builder
module (``<name>_dataset_builder.py``) or its ``__main__``, never its per-sequence internals.
"""

from __future__ import annotations

import ast
import graphlib
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
CHECKED = ("tcjax", "data_pipelines", "benchmarks", "experiments")
EVERYTHING = "everything"


def layer_table(doc_text: str) -> dict[str, tuple[tuple[str, ...], frozenset[str]]]:
    """{layer: (room paths, layers it may import)} from the doc's "## Layers" table.

    A room is a path relative to the repository root (a folder ending in ``/`` or a ``.py``
    file), written in backticks; "may import" lists layer names, ``everything``, or ``—``.
    """
    section = doc_text.split("\n## Layers", 1)
    if len(section) != 2:
        raise ValueError(f"{DOC}: no '## Layers' section")
    rows = [line for line in section[1].split("\n## ", 1)[0].splitlines()
            if line.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    if header[:3] != ["layer", "rooms", "may import"]:
        raise ValueError(f"{DOC}: the layer table's columns are {header}")
    table = {}
    for row in rows[2:]:
        layer, rooms, may = (c.strip() for c in row.strip("|").split("|")[:3])
        paths = tuple(re.findall(r"`([^`]+)`", rooms))
        allowed = frozenset(x.strip() for x in may.split(",") if x.strip() not in ("", "—"))
        table[layer] = (paths, allowed)
    return table


def modules() -> dict[str, Path]:
    """Dotted module name → file, for every Python file of the checked folders (tests apart)."""
    found = {}
    for top in CHECKED:
        for path in sorted((ROOT / top).rglob("*.py")):
            if path.name.endswith("_test.py") or "dummy_data" in path.parts:
                continue
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> Iterator[tuple[str, int]]:
    """(imported module of ``known``, line) for each import of ``path``: a ``from p import x``
    names module ``p.x`` when that is a module, else ``p``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def resolve(dotted: str) -> str | None:
        while dotted and dotted not in known:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for target in targets:
            hit = resolve(target)
            if hit is not None and hit != name:
                yield hit, node.lineno


def room_of(path: Path, table: dict) -> str | None:
    """The layer whose room is the longest prefix of ``path``."""
    rel = path.relative_to(ROOT).as_posix()
    best, best_len = None, -1
    for layer, (rooms, _) in table.items():
        for room in rooms:
            inside = rel == room or (room.endswith("/") and rel.startswith(room))
            if inside and len(room) > best_len:
                best, best_len = layer, len(room)
    return best


def builder_of(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if parts[0] == "data_pipelines" and len(parts) > 1 else None


def layer_violations(graph: dict, known: dict[str, Path], table: dict) -> list[str]:
    """One line per import of ``graph`` that its layer's "may import" does not allow."""
    wrong = []
    for name, targets in graph.items():
        layer = room_of(known[name], table)
        if layer is None:
            continue
        allowed = table[layer][1]
        for target, line in targets:
            to = room_of(known[target], table)
            if to in (None, layer) or EVERYTHING in allowed or to in allowed:
                continue
            wrong.append(f"{known[name].relative_to(ROOT)}:{line} ({layer}) imports "
                         f"{target} ({to})")
    return wrong


def circle(graph: dict) -> list[str] | None:
    """The modules of one import circle of ``graph``, or None."""
    try:
        graphlib.TopologicalSorter(
            {name: {t for t, _ in targets} for name, targets in graph.items()}).prepare()
    except graphlib.CycleError as e:
        return list(e.args[1])
    return None


def builder_violations(graph: dict) -> list[str]:
    """Imports of one builder by another, and of a builder's internals from outside it."""
    wrong = []
    for name, targets in graph.items():
        for target, line in targets:
            builder = builder_of(target)
            if builder is None or builder_of(name) == builder:
                continue
            public = target.endswith(("_dataset_builder", "__main__"))
            if builder_of(name) is not None or not public:
                wrong.append(f"{name}:{line} imports {target}")
    return wrong


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int]]]:
    known = modules()
    return {name: list(imports(name, path, known)) for name, path in known.items()}


def test_the_doc_has_a_layer_table_naming_rooms_that_exist():
    table = layer_table(DOC.read_text())
    assert len(table) >= 8
    for layer, (rooms, allowed) in table.items():
        assert rooms, f"layer {layer!r} names no room"
        for room in rooms:
            assert (ROOT / room).exists(), f"layer {layer!r}: {room} does not exist"
        unknown = allowed - set(table) - {EVERYTHING}
        assert not unknown, f"layer {layer!r} may import unknown layers {sorted(unknown)}"


def test_every_module_lies_in_a_room_of_the_table():
    table = layer_table(DOC.read_text())
    homeless = [name for name, path in modules().items()
                if path.name != "__init__.py" and room_of(path, table) is None]
    assert not homeless, f"modules in no room of {DOC.name}'s layer table: {homeless}"


def test_imports_follow_the_layer_table(graph):
    wrong = layer_violations(graph, modules(), layer_table(DOC.read_text()))
    assert not wrong, "imports against docs/architecture.md's layers:\n" + "\n".join(wrong)


def test_no_import_circle(graph):
    found = circle(graph)
    assert found is None, f"import circle: {' -> '.join(found)}"


def test_builders_are_reached_only_through_their_public_modules(graph):
    wrong = builder_violations(graph)
    assert not wrong, "imports of a builder's internals:\n" + "\n".join(wrong)


def test_the_checks_find_planted_violations(graph):
    """Each check fails on a graph with one bad import added to the real one."""
    known, table = modules(), layer_table(DOC.read_text())
    planted = dict(graph)
    planted["tcjax.models.fusion"] = [*graph["tcjax.models.fusion"],
                                      ("tcjax.training.trainer", 1)]
    new = set(layer_violations(planted, known, table)) - set(layer_violations(graph, known, table))
    assert new == {"tcjax/models/fusion.py:1 (models) imports tcjax.training.trainer (training)"}
    planted["tcjax.geometry.skeleton"] = [*graph["tcjax.geometry.skeleton"],
                                          ("tcjax.geometry.kinematics", 1)]
    assert circle(planted) is not None
    planted = dict(graph)
    planted["data_pipelines.human36m.sequence"] = [
        *graph["data_pipelines.human36m.sequence"],
        ("data_pipelines.total_capture.sequence", 1)]
    planted["benchmarks.pvh_bench"] = [*graph["benchmarks.pvh_bench"],
                                       ("data_pipelines.total_capture.sequence", 2)]
    assert set(builder_violations(planted)) - set(builder_violations(graph)) == {
        "benchmarks.pvh_bench:2 imports data_pipelines.total_capture.sequence",
        "data_pipelines.human36m.sequence:1 imports data_pipelines.total_capture.sequence"}
