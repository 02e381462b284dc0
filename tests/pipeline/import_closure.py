"""Static import closure of each DVC stage's command, and the code deps that cover it.

A stage's command is ``python -m stages.NAME``; its closure is every project file (under
``ucfnet/``, ``stages/``, ``flows/``) that running it can import: every ``import`` statement of
every reached file, inside functions too, plus the ``__init__.py`` of each package on the way.
``from ucfnet.models import UCFNet`` reaches the module that ``ucfnet.models._LAZY_EXPORTS`` names.

Run it to print, per stage, the files its ``deps`` must cover and the ones ``dvc.yaml`` misses::

    python tests/pipeline/import_closure.py [dvc.yaml]
"""

from __future__ import annotations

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


def minimal_cover(root: Path, files: Iterable[Path]) -> list[str]:
    """The files as dvc.yaml deps: a whole folder where every ``.py`` in it (recursively) is needed."""
    files = set(files)
    folders = sorted({parent for f in files for parent in f.parents if parent != Path(".")},
                     key=lambda p: len(p.parts))
    chosen: list[Path] = []
    for folder in folders:
        if any(c in folder.parents for c in chosen):
            continue
        if {p.relative_to(root) for p in (root / folder).rglob("*.py")} <= files:
            chosen.append(folder)
    rest = [f for f in files if not any(c in f.parents for c in chosen)]
    return sorted(str(p) for p in [*chosen, *rest])


def main(argv: list[str]) -> int:
    dvc_yaml = Path(argv[0] if argv else "dvc.yaml").resolve()
    missing_any = False
    for stage in stages_of(dvc_yaml):
        missing = stage.uncovered()
        missing_any |= bool(missing)
        print(f"{stage.name} ({stage.module}, {len(stage.closure)} files)")
        for dep in minimal_cover(dvc_yaml.parent, stage.closure):
            print(f"  - {dep}")
        for path in missing:
            print(f"  MISSING from deps: {path}")
    return 1 if missing_any else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
