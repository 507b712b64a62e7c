"""The scene a run was made in, generated again from its ``scene/scene_spec.json`` (the evaluator
may: it is one of the truth's holders), once per evaluation however many rows need it."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=2)
def _generated(spec_path: str, mtime_ns: int):
    from components.scene.generator import generate
    from schemas.scene import SceneSpec

    return generate(SceneSpec.model_validate_json(Path(spec_path).read_text()))


def run_scene(run_dir: Path):
    spec = (Path(run_dir) / "scene" / "scene_spec.json").resolve()
    return _generated(str(spec), spec.stat().st_mtime_ns)
