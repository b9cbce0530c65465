"""The hardware package imports downward only: each module imports (within the package) only modules
listed before it, as ``hardware/__init__.py`` documents; there is no import circle."""

from __future__ import annotations

import ast
from pathlib import Path

HARDWARE = Path(__file__).resolve().parents[2] / "gear_rattle_nodes" / "gear_rattle_nodes" / "hardware"
LAYERS = ["interface", "keyfile", "grio_session", "encoder_tracker", "udp_driver", "motor_stop", "sim_controller"]


def _package_imports(path: Path) -> set[str]:
    """Sibling modules a module imports (``from .x import``, ``from . import x``), anywhere in it."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            out.update([node.module.split(".")[0]] if node.module else [a.name for a in node.names])
    return out


def test_every_hardware_module_imports_only_the_layers_below_it():
    assert sorted(p.stem for p in HARDWARE.glob("*.py") if p.stem != "__init__") == sorted(LAYERS)
    for i, name in enumerate(LAYERS):
        below = set(LAYERS[:i])
        imported = _package_imports(HARDWARE / f"{name}.py")
        assert imported <= below, f"{name} imports {sorted(imported - below)} from its own layer or above"
    assert "udp_driver" not in _package_imports(HARDWARE / "interface.py")
