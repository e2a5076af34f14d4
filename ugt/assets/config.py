"""Config of the object library build (the ``assets`` section of a preset)."""

from __future__ import annotations

from pydantic import Field, field_validator

from ugt.config import StrictModel


class LibraryConfig(StrictModel):
    """How many procedural objects of which families go into which split; every value is validated."""

    seed: int = 0
    # Families whose objects appear in training (and as unseen objects of seen categories).
    seen_families: list[str] = Field(min_length=1)
    # Families held out entirely: test_unseen_category.
    unseen_families: list[str] = Field(default_factory=list)
    train_per_family: int = Field(ge=1)
    test_seen_per_family: int = Field(ge=0)
    test_unseen_per_family: int = Field(ge=0)
    # Largest dimension of each object, metres. The paper's scales 0.06-0.15 of a unit mesh are ~11.6-29 cm
    # across; the default takes 11.6-15 cm (configs/libraries/default.yaml says why not the larger ones).
    min_size: float = Field(0.116, gt=0.005, le=0.5)
    max_size: float = Field(0.15, gt=0.005, le=0.5)
    cloud_points: int = Field(1024, ge=16, le=65536)
    density: float = Field(500.0, gt=0)
    # CoACD "fast settings" for non-convex shapes.
    coacd_threshold: float = Field(0.08, gt=0.0, le=1.0)
    coacd_max_hulls: int = Field(16, ge=1, le=256)
    workers: int = Field(0, ge=0)  # 0 = one per CPU core

    @field_validator("max_size")
    @classmethod
    def _sizes_ordered(cls, v, info):
        lo = info.data.get("min_size")
        if lo is not None and v < lo:
            raise ValueError(f"max_size {v} is below min_size {lo}")
        return v


def library_preset_path(name: str):
    """configs/libraries/NAME.yaml, the named library definition (``default`` is the embedded library)."""
    from importlib import resources
    from pathlib import Path

    from ugt import UgtError, package_file

    root = Path(str(resources.files("ugt.configs").joinpath("libraries")))
    path = root / f"{name}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in root.glob("*.yaml"))
        if not names:  # not a wrong name: an install without its data files
            package_file("ugt.configs", "libraries", f"{name}.yaml")
        raise UgtError(f"unknown library preset '{name}': choose one of {', '.join(names)} or pass --config FILE.yaml")
    return path


def load_library_config(preset: str | None = None, config: str | None = None) -> LibraryConfig:
    """Load a library definition from a preset name or a YAML path, validated."""
    from ugt.config import read_yaml, validate

    # a --config is a library definition file: the pipeline presets (smoke, demo, paper) are no hint here
    path, data = read_yaml(config if config else library_preset_path(preset or "default"), presets=False)
    return validate(LibraryConfig, data, str(path))
