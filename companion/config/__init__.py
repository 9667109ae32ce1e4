"""YAML -> frozen dataclasses, validated with errors that name file, line, key, value and allowed range.

Every parameter is declared once (:mod:`companion.config.declare`; docs/configuration.md). Only this package
(and the CLIs) read YAML; control/, model/ and estimation/ receive the core's own dataclasses, built here.
"""

from companion.config.errors import ConfigError
from companion.config.scenario import load_scenario

__all__ = ["ConfigError", "load_scenario"]
