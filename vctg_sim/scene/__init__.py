"""A scene: one TOML file that names an ensemble and what to measure and fit on it; the
pipeline that runs it (jam -> measure -> fit -> report -> figures).  The keys:
:mod:`vctg_sim.scene.schema`.
"""

from vctg_sim.scene.fit import fit_scene
from vctg_sim.scene.measure import measure_scene
from vctg_sim.scene.report import write_report
from vctg_sim.scene.run import (
    default_scene_path,
    resolve_scene,
    run_scene,
    shipped_scenes,
)
from vctg_sim.scene.schema import (
    KEYS,
    Scene,
    SceneError,
    load_scene,
    parse_scene,
    scene_reference_markdown,
    scene_template,
)

__all__ = [
    "Scene",
    "SceneError",
    "KEYS",
    "parse_scene",
    "load_scene",
    "scene_reference_markdown",
    "scene_template",
    "run_scene",
    "default_scene_path",
    "shipped_scenes",
    "resolve_scene",
    "measure_scene",
    "fit_scene",
    "write_report",
]
