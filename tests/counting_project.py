"""A throwaway DVC project shaped like the real one for the ingest and trigger tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

STEP = """import pathlib, sys
name = sys.argv[1]
open('ran.log', 'a').write(name + '\\n')
if name == 'target_manifests':
    n = len(list(pathlib.Path('data/ingested/left').iterdir()))
    pathlib.Path('count.txt').write_text(str(n))
else:
    pathlib.Path('adapted.txt').write_text(pathlib.Path('count.txt').read_text())
"""


def counting_project(root: Path) -> None:
    """Make ``root`` a git + DVC project of two stages like the real project's: ``target_manifests``
    counts the ingested pairs (it does not list data/ingested as a dependency, so only a forced run
    sees new pairs), ``adapt`` copies the count. Each stage appends its name to ``ran.log``."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    root.mkdir(exist_ok=True)
    subprocess.run(["git", "init", "-q"], cwd=root, check=True, env=env)
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=root, check=True, env=env)
    (root / "step.py").write_text(STEP)
    py = sys.executable
    (root / "dvc.yaml").write_text(
        f"stages:\n  target_manifests:\n    cmd: {py} step.py target_manifests\n    outs:\n      - count.txt\n"
        f"  adapt:\n    cmd: {py} step.py adapt\n    deps:\n      - count.txt\n    outs:\n      - adapted.txt\n"
    )
