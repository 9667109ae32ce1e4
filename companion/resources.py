"""The configuration files shipped with the project: one way to find them, wherever it is installed.

The files live in the top-level ``config/`` folder of the repository. A wheel (``pip install .``) carries
the same folder as the resource package ``companion._config`` (pyproject.toml maps it onto ``config/``),
so ``config_path("scenarios/a.yaml")`` is

- ``<clone>/config/scenarios/a.yaml`` when this package is imported from a clone (plain ``PYTHONPATH``
  or an editable install): the files being edited are the ones read;
- the installed copy, found with ``importlib.resources``, otherwise (a wheel in any venv, any cwd).

``sim_vehicle.resources`` is the twin for the bundled vehicle, which never imports ``companion``.
Every default path of the companion's commands goes through here; nothing is looked up relative to the
current directory.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["config_path", "config_dir", "RESOURCE_PACKAGE"]

RESOURCE_PACKAGE = "companion._config"
_CHECKOUT = Path(__file__).resolve().parents[1]


def _from_checkout() -> Path | None:
    # a clone: pyproject.toml and config/ beside the package (site-packages has neither pyproject.toml)
    if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "config").is_dir():
        return _CHECKOUT / "config"
    return None


def config_dir() -> Path:
    """The folder holding companion.yaml, controller.yaml, vehicle.yaml and scenarios/."""
    found = _from_checkout()
    if found is not None:
        return found
    try:
        root = resources.files(RESOURCE_PACKAGE)
    except ModuleNotFoundError:
        raise FileNotFoundError(
            f"the shipped configuration is missing: neither {_CHECKOUT / 'config'} (a clone) nor the resource "
            f"package {RESOURCE_PACKAGE} (an installed wheel) exists; reinstall with `pip install .`"
        ) from None
    # pip installs unpack to a folder, so the resource is a real directory (a MultiplexedPath for a
    # package without __init__.py: its first and only location)
    path = root.joinpath("companion.yaml")
    return Path(str(path)).parent


def config_path(relative: str) -> Path:
    """The shipped file ``relative`` (e.g. ``"scenarios/a.yaml"``); FileNotFoundError names the folder searched."""
    base = config_dir()
    path = base / relative
    if not path.is_file():
        raise FileNotFoundError(f"{relative}: not among the shipped configuration files in {base}")
    return path
