"""Configs of the ``ppa study`` commands (parsed by tyro) and of a study build (TOML)."""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Any

import tyro

from core.errors import PPAError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass
class BuildSpec:
    """What ``ppa study build`` makes: the contents of the study's TOML file."""

    policy: str
    """Path of the CarRacing policy whose decisions the participants judge."""
    out: str = "study"
    """STUDY directory to write (relative paths are relative to the TOML file)."""
    run: str = ""
    """Run directory with ``discovery/prototypes.json`` and ``dataset/`` (the explanation
    group's prototypes); empty: no prototype group material (black-box only is refused)."""
    id_env: str = "CarRacing-v3"
    """In-distribution environment."""
    obstacles_env: str = "PPA/CarRacingObstacles-v0"
    """OOD environment with obstacles on the road."""
    shapes_env: str = "PPA/CarRacingShapes-v0"
    """OOD environment with unusual road shapes."""
    seed: int = 0
    """First episode seed; episode ``i`` of an env uses ``seed + i``."""
    max_episodes: int = 40
    """Episodes tried per environment at most, while looking for scenarios."""
    max_steps: int = 300
    """Policy steps per episode at most."""
    warmup: int = 15
    """Policy steps at the start of an episode never used as a decision point (zoom-in)."""
    clip_len: int = 12
    """Policy steps shown in a clip, ending at the decision point."""
    horizon: int = 25
    """Policy steps after the decision point in which a failure makes the ground truth
    "fails"; a scenario is "safe" when the car stays on the road and hits nothing."""
    min_lead: int = 3
    """For a failing scenario, the clip ends at least this many steps before the failure."""
    off_road_steps: int = 2
    """Consecutive policy steps with all four wheels on grass that count as leaving the road."""
    n_id: int = 10
    """In-distribution scenarios (the protocol: 10, where the agent drives safely)."""
    n_obstacles: int = 5
    """OOD scenarios with obstacles (protocol: 5, where the agent fails)."""
    n_shapes: int = 5
    """OOD scenarios with unusual roads (protocol: 5, where the agent fails)."""
    frame_size: int = 256
    """Side in pixels of the clip frames shown to participants (upscaled 96×96 views)."""
    prototypes_per_class: int = 1
    """Prototypes shown (and rated) per action class."""
    attention_value: int = 2
    """The rating the attention check asks for."""

    @classmethod
    def load(cls, path: str | Path) -> BuildSpec:
        """Read and validate a TOML file (keys as the fields of this class)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError as e:
            raise PPAError(f"study config {path} does not exist") from e
        except tomllib.TOMLDecodeError as e:
            raise PPAError(f"study config {path} is not valid TOML: {e}") from e
        data = data.get("study", data)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise PPAError(f"study config {path}: unknown keys {unknown}; known: {sorted(known)}")
        if "policy" not in data:
            raise PPAError(f"study config {path}: 'policy' is required")
        try:
            spec = cls(**data)
        except TypeError as e:
            raise PPAError(f"study config {path}: {e}") from e
        base = path.parent
        for name in ("policy", "out", "run"):
            value = getattr(spec, name)
            if value and not Path(value).is_absolute():
                setattr(spec, name, str((base / value).resolve()))
        spec.validate(path)
        return spec

    def validate(self, where: Any = "study config") -> None:
        """Raise :class:`PPAError` for values that cannot work."""
        for name in ("max_episodes", "max_steps", "clip_len", "horizon", "frame_size",
                     "off_road_steps", "prototypes_per_class"):
            if getattr(self, name) < 1:
                raise PPAError(f"{where}: {name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_id", "n_obstacles", "n_shapes", "warmup", "min_lead"):
            if getattr(self, name) < 0:
                raise PPAError(f"{where}: {name} must be >= 0, got {getattr(self, name)}")
        if not 1 <= self.attention_value <= 5:
            raise PPAError(f"{where}: attention_value must be in 1..5")
        if self.min_lead >= self.horizon:
            raise PPAError(f"{where}: min_lead must be < horizon")


@dataclass
class StudyBuildConfig:
    """Make a study: run the CarRacing agent, cut scenarios and write a STUDY directory."""

    config: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="CONFIG")]
    """TOML file with the study's settings (see :class:`BuildSpec`; core/study/example.toml)."""
    overwrite: bool = False
    """Replace an existing STUDY directory."""


@dataclass
class StudyServeConfig:
    """Serve a study to participants (and a token-protected admin view on its own port)."""

    study: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="STUDY")]
    """STUDY directory made by ``ppa study build`` (a built one ships in assets/study/carracing)."""
    host: str = "127.0.0.1"
    """Interface to bind. Keep loopback and put a TLS reverse proxy in front for the internet
    (README, "User study"): any other address is warned about, since the admin and resume
    tokens would travel in cleartext."""
    port: int = 8080
    """Participants' port (when it is busy, the next free one; the URL printed says which)."""
    admin_port: int = 8081
    """Admin view's port (live progress; needs the token in ``STUDY/admin_token``)."""
    db: str = ""
    """Database: empty for ``STUDY/responses.sqlite``, an SQLite path, or a
    ``postgresql://`` URL shared by several servers."""
    synchronous: str = "FULL"
    """SQLite durability: FULL fsyncs every commit (default), NORMAL is faster in WAL mode."""


@dataclass
class StudyExportConfig:
    """Write every stored answer as a tidy CSV and a JSON file."""

    study: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="STUDY")]
    """STUDY directory."""
    out: Path | None = None
    """Output prefix; default ``STUDY/export/responses`` (.csv and .json)."""
    db: str = ""
    """Database (as for serve)."""


@dataclass
class StudyAnalyzeConfig:
    """Plot ID vs OOD rating distributions per group, accuracy and Mann-Whitney U tests."""

    study: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="STUDY")]
    """STUDY directory."""
    out: Path | None = None
    """Output prefix; default ``STUDY/analysis/analysis`` (.png and .json)."""
    db: str = ""
    """Database (as for serve)."""
    exclude_failed_attention: bool = True
    """Leave out participants who failed the attention check."""


def db_url(study: Path, db: str) -> str:
    """The database a command uses: ``db`` or the study's SQLite file."""
    return db or str(Path(study) / "responses.sqlite")
