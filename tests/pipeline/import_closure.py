"""Static import closure of each DVC stage's command, and the code deps generated from it.

A stage's command is ``python -m stages.NAME``; its closure is every project file (under
``ucfnet/``, ``stages/``, ``flows/``) that running it can import: every ``import`` statement of
every reached file, inside functions too, plus the ``__init__.py`` of each package on the way.
``from ucfnet.models import UCFNet`` reaches the module that ``ucfnet.models._LAZY_EXPORTS`` names.

A stage's code deps in ``dvc.yaml`` are exactly its closure, one file a line, sorted: never a
folder, so a new module re-runs only the stages that import it. The generator lives here, beside
the closure it writes, so the deps test (``test_stage_deps.py``) and the file cannot disagree.
After moving or adding code, rewrite every stage's code deps (its other deps and every comment
stay as they are) with::

    python tests/pipeline/import_closure.py --write [dvc.yaml]

Without ``--write`` it prints the stages whose code deps differ and exits 1 if any does.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml

PROJECT_PACKAGES = ("ucfnet", "stages", "flows")
LAZY_EXPORTS = "_LAZY_EXPORTS"
_MODULE_COMMAND = re.compile(r"python\s+-m\s+([\w.]+)")


def module_file(root: Path, module: str) -> Path | None:
    """The file that defines ``module`` under ``root`` (package ``__init__.py`` or ``.py``), if any."""
    if module.split(".")[0] not in PROJECT_PACKAGES:
        return None
    base = root.joinpath(*module.split("."))
    for candidate in (base / "__init__.py", base.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def _lazy_exports(path: Path) -> dict[str, str]:
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == LAZY_EXPORTS
                                                for t in node.targets):
            return dict(ast.literal_eval(node.value))
    return {}


def _package_of(root: Path, path: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1])


def imported_modules(root: Path, path: Path) -> Iterator[str]:
    """Every module an import statement in ``path`` names (resolving relative and lazy imports)."""
    package = _package_of(root, path)
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            yield base
            init = module_file(root, base)
            lazy = _lazy_exports(init) if init is not None and init.name == "__init__.py" else {}
            for alias in node.names:
                yield lazy.get(alias.name, f"{base}.{alias.name}")


def import_closure(root: Path, module: str) -> set[Path]:
    """Project files reached by importing ``module`` (relative to ``root``)."""
    seen: set[Path] = set()
    pending = [module]
    while pending:
        parts = pending.pop().split(".")
        for depth in range(1, len(parts) + 1):
            path = module_file(root, ".".join(parts[:depth]))
            if path is not None and path not in seen:
                seen.add(path)
                pending.extend(imported_modules(root, path))
    return {path.relative_to(root) for path in seen}


@dataclass(frozen=True)
class StageCode:
    """One stage of dvc.yaml (a ``foreach`` stage once, by its name): its module, closure and deps."""

    name: str
    module: str
    closure: frozenset[Path]
    deps: tuple[str, ...]

    def uncovered(self) -> list[Path]:
        """Files of the closure that no dep (the file itself or a folder above it) covers."""
        covers = [Path(dep) for dep in self.deps]
        return sorted(f for f in self.closure if not any(f == d or d in f.parents for d in covers))


def stages_of(dvc_yaml: Path) -> list[StageCode]:
    """Every stage of ``dvc_yaml`` whose command runs a project module."""
    root = dvc_yaml.parent
    spec = yaml.safe_load(dvc_yaml.read_text(encoding="utf-8"))
    result = []
    for name, stage in spec["stages"].items():
        body = stage.get("do", stage)
        match = _MODULE_COMMAND.search(str(body["cmd"]))
        if match is None:
            continue
        deps = tuple(dep if isinstance(dep, str) else next(iter(dep)) for dep in body.get("deps", []))
        result.append(StageCode(name, match.group(1), frozenset(import_closure(root, match.group(1))), deps))
    return result


def is_code_dep(dep: str) -> bool:
    """Whether a dvc.yaml dep is project code (a file or folder under one of :data:`PROJECT_PACKAGES`)."""
    return Path(dep).parts[0] in PROJECT_PACKAGES


def code_deps(closure: Iterable[Path]) -> list[str]:
    """A closure as dvc.yaml code deps: every file, POSIX paths, sorted."""
    return sorted(path.as_posix() for path in closure)


_STAGE = re.compile(r"^  ([\w-]+):\s*(#.*)?$")
_DEPS = re.compile(r"^(\s+)deps:\s*(#.*)?$")
_ITEM = re.compile(r"^(\s*)-\s+([^\s#:]+)")


def write_code_deps(text: str, closures: dict[str, Iterable[Path]]) -> str:
    """``dvc.yaml``'s text with each stage's code deps replaced by its closure (:func:`code_deps`),
    placed where its first code dep was (first in the list when it had none); every other line, the
    non-code deps and comments included, is kept as it is."""
    lines = text.splitlines(keepends=True)
    out: list[str] = []
    stage: str | None = None
    k = 0
    while k < len(lines):
        line = lines[k]
        if (match := _STAGE.match(line)) is not None:
            stage = match.group(1)
        deps = _DEPS.match(line)
        out.append(line)
        k += 1
        if deps is None or stage not in closures:
            continue
        indent = len(deps.group(1))
        body = []
        while k < len(lines) and (not lines[k].strip() or len(lines[k]) - len(lines[k].lstrip()) > indent):
            body.append(lines[k])
            k += 1
        while body and not body[-1].strip():  # the blank line before the next key is not the list's
            k -= 1
            body.pop()
        items = [m for m in (_ITEM.match(item) for item in body) if m is not None]
        generated = [f"{items[0].group(1) if items else ' ' * (indent + 2)}- {dep}\n"
                     for dep in code_deps(closures[stage])]
        if not any(is_code_dep(m.group(2)) for m in items):
            out.extend(generated)
        for item in body:
            if (m := _ITEM.match(item)) is not None and is_code_dep(m.group(2)):
                out.extend(generated)
                generated = []
            else:
                out.append(item)
    return "".join(out)


def generated_dvc_yaml(dvc_yaml: Path) -> str:
    """The text ``dvc_yaml`` should have: its own, with every stage's code deps generated."""
    closures = {stage.name: stage.closure for stage in stages_of(dvc_yaml)}
    return write_code_deps(dvc_yaml.read_text(encoding="utf-8"), closures)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description="Each DVC stage's code deps: its import closure, one file a line.")
    parser.add_argument("dvc_yaml", nargs="?", default="dvc.yaml", type=Path)
    parser.add_argument("--write", action="store_true", help="rewrite the code deps in dvc.yaml (else: report)")
    args = parser.parse_args(argv)
    dvc_yaml = args.dvc_yaml.resolve()
    if args.write:
        text = generated_dvc_yaml(dvc_yaml)
        changed = text != dvc_yaml.read_text(encoding="utf-8")
        if changed:
            dvc_yaml.write_text(text, encoding="utf-8")
        print(f"{dvc_yaml}: code deps {'rewritten' if changed else 'already generated'}")
        return 0
    differs = False
    for stage in stages_of(dvc_yaml):
        listed = [dep for dep in stage.deps if is_code_dep(dep)]
        wanted = code_deps(stage.closure)
        if listed != wanted:
            differs = True
            print(f"{stage.name} ({stage.module}, {len(stage.closure)} files)")
            print("".join(f"  + {dep}\n" for dep in wanted if dep not in listed), end="")
            print("".join(f"  - {dep}\n" for dep in listed if dep not in wanted), end="")
            if sorted(listed) == wanted:
                print("  (same files, not sorted)")
    if differs:
        print(f"rewrite them: python tests/pipeline/import_closure.py --write {dvc_yaml.name}")
    return 1 if differs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
