"""A stage stopped with SIGTERM leaves no temporary folder and keeps its previous output."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

STAGE = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from ucfnet.io.atomic import atomic_directory
    from ucfnet.runtime.stage import run_stage

    def main():
        with atomic_directory(Path(sys.argv[1])) as tmp:
            (tmp / "half.npz").write_bytes(b"half-written")
            print("writing", flush=True)
            time.sleep(60)

    run_stage(main)
    """
)


def test_sigterm_unwinds_the_atomic_writer(tmp_path: Path) -> None:
    target = tmp_path / "predictions"
    target.mkdir()
    (target / "kept.npz").write_bytes(b"previous run")
    script = tmp_path / "stage.py"
    script.write_text(STAGE)
    process = subprocess.Popen([sys.executable, str(script), str(target)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "writing"
    os.kill(process.pid, signal.SIGTERM)
    assert process.wait(timeout=30) == 128 + signal.SIGTERM
    assert sorted(p.name for p in tmp_path.iterdir()) == ["predictions", "stage.py"]  # no .predictions.* left
    assert [p.name for p in target.iterdir()] == ["kept.npz"]
