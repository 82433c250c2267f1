"""What a built scene gives back: MuJoCo's asset cache and last XML, glibc's free pages."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from evabench import memory


def textured_model(folder: Path) -> mujoco.MjModel:
    """A model with one texture read from a PNG file (MuJoCo caches what it reads from files)."""
    from PIL import Image

    pixels = np.random.default_rng(0).integers(0, 256, size=(256, 256, 3), dtype=np.uint8)
    Image.fromarray(pixels).save(folder / "noise.png")
    return model_with(f'<texture name="noise" type="2d" file="{folder / "noise.png"}"/>')


def model_with(texture: str) -> mujoco.MjModel:
    xml = f"""<mujoco><asset>{texture}<material name="m" texture="{texture.split('"')[1]}"/></asset>
      <worldbody><geom type="box" size="1 1 1" material="m"/></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def test_give_back_build_memory_empties_mujocos_asset_cache(tmp_path):
    textured_model(tmp_path)
    cache = mujoco.mj_getCache()
    assert mujoco.mj_getCacheSize(cache) > 0, "MuJoCo kept the decoded texture for a next compile"
    memory.give_back_build_memory()
    assert mujoco.mj_getCacheSize(cache) == 0


@pytest.mark.slow
def test_a_built_scene_holds_no_asset_cache(cameras):
    from evabench.scene import LiberoScene

    with LiberoScene("libero_object", 0, cameras=cameras):
        assert mujoco.mj_getCacheSize(mujoco.mj_getCache()) == 0
