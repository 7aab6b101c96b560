"""The radio knows only cflib: it never imports the simulator (the composition layer installs
the simulator's CRTP driver before a ``sim://`` connect)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import groundstation.radio

RADIO_DIR = Path(groundstation.radio.__file__).parent


def test_no_radio_module_imports_the_simulator():
    offenders = []
    for path in RADIO_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.startswith("groundstation.sim")]
    assert offenders == []


def test_using_the_radio_loads_no_simulator_module():
    code = (
        "import sys, asyncio\n"
        "from groundstation.radio import Radio, ConnectionFailed\n"
        "async def main():\n"
        "    try:\n"
        "        await Radio('sim://nowhere').connect()\n"
        "    except ConnectionFailed as exc:\n"
        "        print(exc)\n"
        "    print(sorted(m for m in sys.modules if m.startswith('groundstation.sim')))\n"
        "asyncio.run(main())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    lines = out.stdout.strip().splitlines()
    assert lines[-1] == "[]", out.stdout + out.stderr
    # Without the simulator's driver a sim:// URI fails typed, and says what is missing.
    assert "sim://nowhere" in lines[0] and "install_sim_driver" in lines[0]
