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
        # MuJoCo 4 ships its bindings as mujoco-core (the import name stays mujoco; newton 1.9's mujoco-warp 4.1
        # needs it): name the distribution that is installed, so a record says which MuJoCo stepped it
        if dist == "mujoco" and version(dist) is None and version("mujoco-core") is not None:
            dist = "mujoco-core"
        out[dist] = version(dist)
    return {**out, "python": platform.python_version()}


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
