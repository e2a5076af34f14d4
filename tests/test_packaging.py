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


def test_version_names_the_stack_on_one_line():
    """`ugt --version`: ugt's version and the installed newton, mujoco-warp, ..., each as pip knows it."""
    import os
    import platform
    import subprocess
    import sys
    from importlib import metadata

    from ugt import STACK, __version__

    out = subprocess.run([sys.executable, "-m", "ugt.cli", "--version"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "40"})  # narrow: not wrapped
    assert out.returncode == 0, out.stderr
    def installed(d):  # MuJoCo 4's bindings are the mujoco-core distribution (newton 1.9 / mujoco-warp 4.1)
        try:
            return d, metadata.version(d)
        except metadata.PackageNotFoundError:
            if d != "mujoco":
                raise
            return "mujoco-core", metadata.version("mujoco-core")

    stack = ", ".join("%s %s" % installed(d) for d in STACK) + f", python {platform.python_version()}"
    assert out.stdout == f"ugt {__version__} ({stack})\n"


def test_the_wheel_runs_outside_the_checkout(tmp_path):
    """A user's `pip install ugt-*.whl`: the built wheel alone (not this checkout, not the editable install)
    validates every preset, loads every library preset, and converts the hand from its packaged resource; with
    those data files removed, each command that needs one ends in one line saying to reinstall."""
    import os
    import shutil
    import subprocess
    import sys

    src = tmp_path / "src"  # a copy, so that the build's build/ and egg-info stay out of the checkout
    for name in ("ugt", "kernels", "assets", "configs"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(pip + ["wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"), str(src)],
                   check=True, capture_output=True)
    (wheel,) = (tmp_path / "dist").glob("ugt-*.whl")
    site = tmp_path / "site"
    subprocess.run(pip + ["install", "--no-deps", "--no-index", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    shutil.rmtree(src)  # nothing may come from the copy either
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}  # ahead of the editable install's finder
    presets = sorted(p.stem for p in (ROOT / "configs" / "presets").glob("*.yaml"))
    libraries = sorted(p.stem for p in (ROOT / "configs" / "libraries").glob("*.yaml"))
    probe = f"""
import ugt, ugt.kernels.distance
from ugt.config import validate_config
from ugt.assets.config import load_library_config
assert ugt.__file__.startswith({str(site)!r}) and ugt.kernels.distance.__file__.startswith({str(site)!r})
for name in {presets!r}:
    validate_config(name)
    print("preset", name)
for name in {libraries!r}:
    print("library", name, len(load_library_config(preset=name).seen_families))
"""
    out = subprocess.run([sys.executable, "-c", probe], cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    lines = [line.split() for line in out.stdout.splitlines()]
    assert [w[1] for w in lines if w[0] == "preset"] == presets
    assert [w[1] for w in lines if w[0] == "library" and int(w[2]) > 0] == libraries
    hand = subprocess.run([sys.executable, "-m", "ugt.cli", "assets", "hand", "--out", "hand"], cwd=cwd, env=env,
                          capture_output=True, text=True)
    assert hand.returncode == 0, hand.stderr
    assert "18 actuated" in hand.stdout and (cwd / "hand" / "hand.usda").stat().st_size > 0
    # An install that lost its data files says so, in one line, and how to mend it (not "unknown preset").
    for lost in [site / "ugt/resources/hand.yaml", site / "ugt/configs/presets/smoke.yaml",
                 *(site / "ugt/configs/libraries").glob("*.yaml")]:
        lost.unlink()
    for cmd in (["assets", "hand", "--out", "hand2"], ["pipeline", "--preset", "smoke", "--out", "run"],
                ["assets", "build", "--preset", "default", "--out", "lib"]):
        broken = subprocess.run([sys.executable, "-m", "ugt.cli", *cmd], cwd=cwd, env=env, capture_output=True,
                                text=True)
        assert broken.returncode == 2 and len(broken.stderr.strip().splitlines()) == 1, broken.stderr
        assert "missing from the installed ugt" in broken.stderr and "reinstall" in broken.stderr, broken.stderr
    assert not any((cwd / name).exists() for name in ("hand2", "run", "lib"))


def test_stack_versions_name_the_mujoco_that_an_import_finds(tmp_path):
    # MuJoCo 3 (the mujoco distribution) and MuJoCo 4 (mujoco-core, the same import name) can both be on the path,
    # as in bench_env_alt's: the record must name the one whose module an import finds first
    import json
    import os
    import subprocess
    import sys

    def site(name, dist, version):
        d = tmp_path / name
        (d / "mujoco").mkdir(parents=True)
        (d / "mujoco" / "__init__.py").write_text("")
        info = d / f"{dist.replace('-', '_')}-{version}.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
        return str(d)

    three, four = site("three", "mujoco", "3.99.0"), site("four", "mujoco-core", "4.99.0")
    code = "import json, ugt; print(json.dumps(ugt.stack_versions()))"
    for path, dist, version in ((f"{four}{os.pathsep}{three}", "mujoco-core", "4.99.0"),
                                (f"{three}{os.pathsep}{four}", "mujoco", "3.99.0")):
        env = {**os.environ, "PYTHONPATH": path + os.pathsep + os.environ.get("PYTHONPATH", "")}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        v = json.loads(out.stdout)
        assert v[dist] == version and ({"mujoco", "mujoco-core"} - {dist}).isdisjoint(v), (path, v)
