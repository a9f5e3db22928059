"""The README's library example runs as written (a subprocess, like a user's script)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e


def test_readme_example_runs():
    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    code = blocks[0] + "\nassert result.ok and len(result.iteration_cost) == 21\n"
    code += "import numpy as np\nassert np.all(np.diff(result.iteration_cost) <= 1e-9 * 600)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "596.68" in out.stdout
