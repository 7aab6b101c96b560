"""Core modules never import the UI: only groundstation/dashboard/ may import textual."""

import ast
from pathlib import Path

import groundstation

PACKAGE = Path(groundstation.__file__).parent
UI_MODULES = {"textual", "rich"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_only_the_dashboard_imports_textual():
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "dashboard" and rel.name != "settings.py":
            continue
        if _imports(path) & UI_MODULES:
            offenders.append(str(rel))
    assert offenders == []


def test_the_scan_sees_real_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from textual.app import App\nimport os\n")
    assert "textual" in _imports(probe)


def test_core_import_does_not_load_textual():
    import subprocess
    import sys

    code = (
        "import sys, groundstation.profile, groundstation.frames, groundstation.bus, "
        "groundstation.records; print('textual' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
