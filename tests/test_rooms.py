"""The low rooms of ``ucfnet/`` import only rooms below them (DESIGN.md's layout), function-level
imports included: ``data/`` never reaches up to the network, the filters or the evaluation, and
``inference/`` never reaches up to the pseudo-labels that it serves (it did, for the targets'
range check, until that moved into ``data/``)."""

from __future__ import annotations

from pathlib import Path

from pipeline.import_closure import imported_modules

PACKAGE = Path(__file__).resolve().parents[1] / "ucfnet"

#: each low room and the rooms it may import besides itself
MAY_IMPORT = {
    "models": {"errors"},
    "data": {"config", "errors", "io", "spec_options"},
    "inference": {"colorize", "config", "data", "errors", "io", "metrics", "models", "runtime", "spec_options"},
}


def imported_rooms(module: Path, root: Path = PACKAGE.parent) -> set[str]:
    """The ``ucfnet`` rooms (first name below the package) that ``module`` imports anywhere in it
    (the deps generator's reading of imports)."""
    return {name.split(".")[1] for name in imported_modules(root, module) if name.startswith("ucfnet.")}


def test_the_low_rooms_import_only_rooms_below_them():
    upward = [f"{module.relative_to(PACKAGE.parent)} imports ucfnet.{higher}"
              for room, allowed in MAY_IMPORT.items()
              for module in sorted((PACKAGE / room).rglob("*.py"))
              for higher in sorted(imported_rooms(module) - allowed - {room})]
    assert not upward, "; ".join(upward)


def test_an_upward_import_is_found_inside_a_function(tmp_path):
    module = tmp_path / "folder.py"
    module.write_text("def f():\n    from ucfnet.pseudo_labels.filters import apply\n    return apply\n")
    assert imported_rooms(module, root=tmp_path) == {"pseudo_labels"}
