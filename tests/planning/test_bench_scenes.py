"""The hand-written planning scenes of bench/bench_plan.py (bench/scenes/) stay valid scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlugrasp_cli.sim import SimWorld, load_scene

SCENES = sorted((Path(__file__).resolve().parents[2] / "bench" / "scenes").glob("*.json"))


def test_there_are_at_least_two_hand_written_scenes() -> None:
    assert len(SCENES) >= 2


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_a_bench_scene_has_occluders_of_different_heights_and_a_camera_above_the_table(path: Path) -> None:
    scene = load_scene(path)
    occluders = [o for o in scene.objects if o.role == "occluder"]
    assert len(occluders) >= 2
    tops = {
        round(
            o.xyz[2]
            + max(p.T_object_part[2, 3] + 0.5 * (p.size[2] if p.size else p.height or 0.0) for p in o.parts),
            3,
        )
        for o in occluders
    }
    assert len(tops) == len(occluders)  # every occluder at its own height
    for seed in range(3):  # perturbed trials are drawn without error
        trial = scene.perturbed(np.random.default_rng(seed))
        camera = SimWorld(trial).T_world_camera(trial.start_joints)
        assert camera[2, 3] > 0.2  # above the table, looking down at it
        assert camera[2, 2] < 0
