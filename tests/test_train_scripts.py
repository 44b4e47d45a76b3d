"""scripts/train_gpu.sh reads its training set from scripts/train_default.sh's build lines."""
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_train_gpu_parses_every_build_line_of_train_default():
    default = (ROOT / "scripts" / "train_default.sh").read_text()
    # the calls of build() (not its definition): "build FAMILY:N COUNT SEED LIMIT NAME"
    calls = [line.split() for line in default.splitlines() if re.match(r"^\s+build [a-z-]+:\d+ ", line)]
    assert calls, "train_default.sh has no build calls"
    out = subprocess.run(["bash", str(ROOT / "scripts" / "train_gpu.sh")], env={"LIST_DATA": "1", "PATH": "/usr/bin:/bin"},
                         capture_output=True, text=True, check=True).stdout.split()
    parsed = [row.split("|") for row in out]
    assert [(p[0], p[1], p[2], p[4]) for p in parsed] == [(c[1], c[2], c[3], c[5]) for c in calls]
    assert [p[3] for p in parsed] == [c[4].strip('"') for c in calls]  # the time limit, empty for none
