"""ugt: UniGraspTransformer on NVIDIA Newton.

Data flow: assets -> sim -> teachers -> trajectories -> encoders -> student -> evaluation.
"""

__version__ = "0.1.0"

# What a bug report or a benchmark result needs beside ugt's own version: the stack that steps and trains.
STACK = ("newton", "mujoco-warp", "mujoco", "warp-lang", "torch", "rsl-rl-lib")


def stack_versions() -> dict[str, str | None]:
    """The installed version of each STACK distribution (None: not installed), read from the package metadata
    without importing it, and Python's."""
    import platform
    from importlib import metadata

    def version(dist: str) -> str | None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    out = {}
    for dist in STACK:
        if dist == "mujoco":
            dist = _mujoco_distribution()
        out[dist] = version(dist)
    return {**out, "python": platform.python_version()}


def _mujoco_distribution() -> str:
    """Which distribution's ``mujoco`` an import finds first: mujoco (MuJoCo 3) or mujoco-core (MuJoCo 4 ships its
    bindings so, under the same import name; newton 1.9's mujoco-warp 4.1 needs it). Both can be on the path, as
    in bench_env_alt's (the other stack's wheels first on PYTHONPATH), so the metadata alone cannot say which
    MuJoCo stepped a run. Found without importing it."""
    import importlib.util
    from importlib import metadata
    from pathlib import Path

    spec = importlib.util.find_spec("mujoco")
    if spec is None or not spec.origin:
        return "mujoco"
    site = Path(spec.origin).resolve().parents[1]  # .../site/mujoco/__init__.py -> .../site
    for dist in ("mujoco", "mujoco-core"):
        try:
            if Path(metadata.distribution(dist).locate_file("")).resolve() == site:
                return dist
        except metadata.PackageNotFoundError:
            continue
    return "mujoco"


class UgtError(Exception):
    """A user-facing error: one line that names the bad input and the fix. The CLI prints it without a traceback."""


def package_file(package: str, *parts: str):
    """The path of a data file that ugt installs inside ``package`` (its presets, library definitions, the hand's
    settings). One missing is an install without its data files, not bad input: the error says to reinstall."""
    from importlib import resources
    from pathlib import Path

    path = Path(str(resources.files(package).joinpath(*parts)))
    if not path.is_file():
        raise UgtError(f"{path}: missing from the installed ugt (package {package}); reinstall it "
                       "(`pip install --force-reinstall --no-deps ugt-*.whl`, or `pip install -e .` in a checkout)")
    return path
