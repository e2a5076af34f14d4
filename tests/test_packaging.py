"""Packaging: every package of the source tree is installed by a normal (non-editable) install."""

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {"ugt." + ".".join(p.parent.relative_to(ROOT / "ugt").parts) if p.parent != ROOT / "ugt" else "ugt"
             for p in (ROOT / "ugt").rglob("__init__.py") if "__pycache__" not in p.parts}
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
    for name, folder in cfg["package-dir"].items():
        assert (ROOT / folder).is_dir(), name


def test_cli_stages_are_packaged():
    cli = (ROOT / "ugt" / "cli.py").read_text()
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    for mod in re.findall(r'"(ugt\.[a-z_.]+)\.cli"', cli):
        assert mod in listed, f"CLI stage {mod} is not in [tool.setuptools] packages"
