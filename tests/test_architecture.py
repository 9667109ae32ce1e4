"""Architecture rules, checked in a fresh interpreter so that nothing else has imported the modules."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PURE = ["companion/model", "companion/control", "companion/estimation"]
FORBIDDEN_MODULES = {"socket", "pymavlink", "yaml", "subprocess", "time", "asyncio", "threading"}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_pure_packages_import_no_io_or_clock():
    offenders = []
    for d in PURE:
        for f in (ROOT / d).rglob("*.py"):
            bad = _imports(f) & FORBIDDEN_MODULES
            if bad:
                offenders.append(f"{f.relative_to(ROOT)}: {sorted(bad)}")
    assert not offenders, offenders


def test_pure_packages_do_not_pull_io_modules_at_runtime():
    mods = []
    for d in PURE:
        for f in sorted((ROOT / d).rglob("*.py")):
            rel = f.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods.append(".".join(parts))
    code = (
        "import sys, importlib\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        # 'socket' is not listed: scipy (under filterpy) loads it on import; the AST test above keeps our
        # own pure code from importing it
        "bad = sorted(k for k in ('pymavlink', 'yaml', 'companion.mavlink', 'companion.runtime', 'companion.config') if k in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"pure packages pulled in: {out.stdout.strip()}"


def test_sim_vehicle_never_imports_companion():
    offenders = [
        str(f.relative_to(ROOT)) for f in (ROOT / "sim_vehicle").rglob("*.py") if "companion" in _imports(f)
    ]
    assert not offenders, offenders


def _full_imports(path: pathlib.Path) -> set[str]:
    """Every absolute module name imported anywhere in the file (also inside functions and TYPE_CHECKING)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _resolved_imports(path: pathlib.Path, root: pathlib.Path = ROOT) -> set[str]:
    """Every module a file imports, relative imports resolved against its package, ``from X import y`` also
    counted as ``X.y`` (y may be a module), everywhere in the file (functions, TYPE_CHECKING blocks)."""
    pkg = list(path.relative_to(root).with_suffix("").parts[:-1])
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = pkg[: len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def test_pure_core_imports_nothing_from_the_config_layer():
    # The core owns its spec types (companion/control/spec.py, settings.py, model/params.py); the config layer
    # builds them. Every import counts: inside functions and under TYPE_CHECKING too (ast.walk sees them all).
    offenders = []
    for d in PURE:
        for f in sorted((ROOT / d).rglob("*.py")):
            tree = ast.parse(f.read_text(), filename=str(f))
            bad = sorted(m for m in _resolved_imports(f) if m == "companion.config" or m.startswith("companion.config."))
            # a string annotation naming the config layer would be duck typing on a config shape by name
            bad += sorted({n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
                           and "companion.config" in n.value and len(n.value) < 80})
            if bad:
                offenders.append(f"{f.relative_to(ROOT)}: {bad}")
    assert not offenders, offenders


def test_the_config_rule_sees_relative_and_type_checking_imports(tmp_path):
    f = tmp_path / "companion" / "control" / "probe.py"
    f.parent.mkdir(parents=True)
    f.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..config import scenario\n"
                 "def g():\n    from companion import config\n")
    found = _resolved_imports(f, tmp_path)
    assert "companion.config.scenario" in found and "companion.config" in found


def _product_files():
    """Everything that flies: companion/ without the lab."""
    for f in sorted((ROOT / "companion").rglob("*.py")):
        if f.relative_to(ROOT).parts[1] != "lab":
            yield f


def test_product_never_imports_the_lab_or_the_bundled_vehicle():
    offenders = []
    for f in _product_files():
        bad = sorted(m for m in _full_imports(f)
                     if m == "sim_vehicle" or m.startswith("sim_vehicle.") or m == "companion.lab"
                     or m.startswith("companion.lab."))
        if bad:
            offenders.append(f"{f.relative_to(ROOT)}: {bad}")
    assert not offenders, offenders


def test_the_fly_command_does_not_load_the_lab_or_the_vehicle():
    code = (
        "import sys, companion.cli, companion.cli.fly, companion.runtime.flight\n"
        "print(','.join(sorted(k for k in sys.modules if k.startswith(('companion.lab', 'sim_vehicle')))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"fly pulled in: {out.stdout.strip()}"


def test_only_mavlink_package_imports_pymavlink_in_companion():
    offenders = []
    for f in (ROOT / "companion").rglob("*.py"):
        rel = f.relative_to(ROOT)
        # the lab's fuzz and echo tools build raw frames; the product's link lives in companion/mavlink
        if rel.parts[1] in ("mavlink", "lab"):
            continue
        if "pymavlink" in _imports(f):
            offenders.append(str(rel))
    assert not offenders, offenders
