"""Scene layer: TOML scenes turned into typed, validated configuration."""

from epimech.scene.keys import BoundaryConfig, SceneError
from epimech.scene.schema import (
    DiscretisationConfig,
    GeometryConfig,
    InitialConfig,
    LoadingConfig,
    ModelConfig,
    OutputConfig,
    Scene,
    SceneMeta,
    SignalConfig,
    SolverConfig,
    TimeConfig,
    load_scene,
)

__all__ = [
    "BoundaryConfig",
    "DiscretisationConfig",
    "GeometryConfig",
    "InitialConfig",
    "LoadingConfig",
    "ModelConfig",
    "OutputConfig",
    "Scene",
    "SceneError",
    "SceneMeta",
    "SignalConfig",
    "SolverConfig",
    "TimeConfig",
    "load_scene",
]
