"""What a built scene gives back: MuJoCo's asset cache and last XML, and its texture pixels' pages."""

from __future__ import annotations

import hashlib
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


#: 48 MiB of pixels.
LARGE = '<texture name="large" type="2d" builtin="checker" width="4096" height="4096" rgb1="1 0 0" rgb2="0 0 1"/>'


def mapping_of(address: int) -> dict[str, str]:
    """The /proc/self/smaps entry of the mapping holding `address`: its header line and fields."""
    entry: dict[str, str] | None = None
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()[0]
        if "-" in head and ":" not in head:
            low, high = (int(x, 16) for x in head.split("-"))
            entry = {"line": line} if low <= address < high else None
        elif entry is not None:
            key, value = line.split(":", 1)
            entry[key] = value.strip()
            if key == "VmFlags":
                return entry
    raise AssertionError(f"no mapping holds {address:#x}")


def digest(model: mujoco.MjModel) -> str:
    return hashlib.sha256(np.asarray(model.tex_data)).hexdigest()


def test_give_back_build_memory_empties_mujocos_asset_cache(tmp_path):
    textured_model(tmp_path)
    cache = mujoco.mj_getCache()
    assert mujoco.mj_getCacheSize(cache) > 0, "MuJoCo kept the decoded texture for a next compile"
    memory.give_back_build_memory()
    assert mujoco.mj_getCacheSize(cache) == 0


def test_texture_pixels_on_disk_read_the_same_and_leave_the_resident_set():
    model = model_with(LARGE)
    before = digest(model)
    assert memory.keep_render_data_on_disk(model)
    assert memory.render_data_on_disk(model)
    middle = np.asarray(model.tex_data).ctypes.data + model.ntexdata // 2
    assert "(deleted)" in mapping_of(middle)["line"], "the pages are a mapping of an unlinked file"
    assert digest(model) == before  # read back from the file
    assert mapping_of(middle)["Rss"] != "0 kB"
    memory.evict_render_data(model)
    assert mapping_of(middle)["Rss"] == "0 kB"
    assert digest(model) == before
    assert memory.keep_render_data_on_disk(model), "a second call is a no-op"


def test_a_write_to_data_on_disk_stays_through_evictions():
    model = model_with(LARGE)
    assert memory.keep_render_data_on_disk(model)
    pixels = np.asarray(model.tex_data)
    pixels[model.ntexdata // 2] ^= 0xFF
    written = digest(model)
    memory.evict_render_data(model)
    assert mapping_of(pixels.ctypes.data + model.ntexdata // 2)["Rss"] == "4 kB", "only the written page stays"
    assert digest(model) == written


def test_a_model_without_room_for_whole_pages_keeps_its_textures_in_memory():
    model = model_with('<texture name="small" type="2d" builtin="checker" width="8" height="8"/>')
    assert not memory.keep_render_data_on_disk(model)
    assert not memory.render_data_on_disk(model)
    memory.evict_render_data(model)  # nothing to drop: the pixels stay
    assert np.asarray(model.tex_data).any()


@pytest.mark.slow
def test_a_built_scene_holds_no_asset_cache_and_what_only_its_renderer_reads_on_disk(cameras):
    from evabench.scene import LiberoScene

    with LiberoScene("libero_object", 0, cameras=cameras) as scene:
        assert mujoco.mj_getCacheSize(mujoco.mj_getCache()) == 0
        assert memory.render_data_on_disk(scene.model)
        for name in memory.RENDER_DATA:
            array = np.asarray(getattr(scene.model, name))
            mapping = mapping_of(array.ctypes.data + array.nbytes // 2)
            assert "(deleted)" in mapping["line"], name
            assert mapping["Rss"] == "0 kB", f"{name}: the renderer's upload read it back; it drops it after"
