"""A scene: one TOML file that names an ensemble and what to measure and fit on it; the
pipeline that runs it (jam -> measure -> fit -> report -> figures).
"""

from vctg_sim.scene.fit import fit_scene
from vctg_sim.scene.measure import measure_scene
from vctg_sim.scene.report import write_report
from vctg_sim.scene.run import (
    Scene,
    SceneError,
    default_scene_path,
    load_scene,
    parse_scene,
    run_scene,
)

__all__ = [
    "Scene",
    "SceneError",
    "parse_scene",
    "load_scene",
    "run_scene",
    "default_scene_path",
    "measure_scene",
    "fit_scene",
    "write_report",
]
