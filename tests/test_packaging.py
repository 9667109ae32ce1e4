"""Packaging: the wheel carries every module and every shipped configuration file, and an installed wheel
finds its configuration through importlib.resources from any working directory (no clone around it)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG_FILES = sorted(p.relative_to(ROOT / "config").as_posix() for p in (ROOT / "config").rglob("*.yaml"))
RESOURCE_PACKAGES = {"companion._config": "companion/_config", "sim_vehicle._config": "sim_vehicle/_config"}


def _source_packages() -> set[str]:
    return {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("companion", "sim_vehicle")
        for p in (ROOT / top).rglob("__init__.py")
        if "__pycache__" not in p.parts
    }


def test_pyproject_lists_every_package_and_maps_the_config_folder():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(meta["packages"])
    assert listed - set(RESOURCE_PACKAGES) == _source_packages(), "pyproject.toml [tool.setuptools] packages"
    for pkg in RESOURCE_PACKAGES:
        assert meta["package-dir"][pkg] == "config"
        assert pkg in listed


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (whl,) = out.glob("*.whl")
    return whl


@pytest.mark.xdist_group("wheel")  # the module's wheel, built once on one worker
def test_wheel_contains_every_module_and_config_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {
        p.relative_to(ROOT).as_posix()
        for top in ("companion", "sim_vehicle")
        for p in (ROOT / top).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    assert modules - names == set()
    assert len(CONFIG_FILES) >= 12
    for prefix in RESOURCE_PACKAGES.values():
        missing = [f for f in CONFIG_FILES if f"{prefix}/{f}" not in names]
        assert not missing, f"{prefix}: {missing}"


@pytest.mark.xdist_group("wheel")  # the module's wheel, built once on one worker
def test_unpacked_wheel_finds_its_config_from_any_directory(wheel, tmp_path):
    # what pip does with a pure-Python wheel: unpack it into site-packages; here a folder on PYTHONPATH
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = (
        "import companion, sim_vehicle\n"
        "from companion.resources import config_path\n"
        "from sim_vehicle.resources import config_path as vehicle_config_path\n"
        "from companion.config.controller import DEFAULT_CONTROLLER_CONFIG\n"
        "from companion.lab.demo import DEFAULT_SCENARIO\n"
        "from companion.config import load_scenario\n"
        "print(companion.__file__)\n"
        "print(config_path('scenarios/a.yaml'))\n"
        "print(vehicle_config_path('vehicle.yaml'))\n"
        "print(DEFAULT_CONTROLLER_CONFIG)\n"
        "print(load_scenario(DEFAULT_SCENARIO).name)\n"
    )
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    proc = subprocess.run([sys.executable, "-c", code], cwd=run_dir, capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    assert lines[0] == str(site / "companion" / "__init__.py")
    assert lines[1] == str(site / "companion" / "_config" / "scenarios" / "a.yaml")
    assert lines[2] == str(site / "sim_vehicle" / "_config" / "vehicle.yaml")
    assert lines[3] == str(site / "companion" / "_config" / "controller.yaml")
    assert lines[4] == "a"


def test_clone_reads_its_own_config_folder():
    from companion import resources as cres
    from sim_vehicle import resources as vres

    assert cres.config_path("scenarios/a.yaml") == ROOT / "config" / "scenarios" / "a.yaml"
    assert vres.config_path("vehicle.yaml") == ROOT / "config" / "vehicle.yaml"


def test_missing_config_file_names_the_folder():
    from companion.resources import config_path

    with pytest.raises(FileNotFoundError, match=r"scenarios/zz\.yaml: not among the shipped configuration files in .*config"):
        config_path("scenarios/zz.yaml")


@pytest.mark.xdist_group("wheel")  # the module's wheel, built once on one worker
def test_wheel_carries_the_license(wheel):
    z = zipfile.ZipFile(wheel)
    lic = [n for n in z.namelist() if n.endswith(".dist-info/LICENSE") or "/licenses/LICENSE" in n]
    assert lic, "LICENSE missing from the wheel's dist-info"
    assert z.read(lic[0]).decode().startswith("MIT License")
    meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
    assert "License: MIT" in z.read(meta).decode() or "License-Expression: MIT" in z.read(meta).decode()


@pytest.mark.parametrize("cmd, prog", [(["-m", "companion", "--version"], "companion"),
                                       (["-m", "sim_vehicle.cli", "--version"], "sim-vehicle")])
def test_version_option_prints_the_project_version(cmd, prog):
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    proc = subprocess.run([sys.executable, *cmd], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"{prog} {version} (planar-cbf-companion, Python ")
