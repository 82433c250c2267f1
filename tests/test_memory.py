"""What a built scene gives back: MuJoCo's asset cache and last XML, and its texture pixels' pages."""

from __future__ import annotations

import hashlib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from evabench.sim import memory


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
    from evabench.sim.scene import LiberoScene

    with LiberoScene("libero_object", 0, cameras=cameras) as scene:
        assert mujoco.mj_getCacheSize(mujoco.mj_getCache()) == 0
        assert memory.render_data_on_disk(scene.model)
        for name in memory.RENDER_DATA:
            array = np.asarray(getattr(scene.model, name))
            mapping = mapping_of(array.ctypes.data + array.nbytes // 2)
            assert "(deleted)" in mapping["line"], name
            assert mapping["Rss"] == "0 kB", f"{name}: the renderer's upload read it back; it drops it after"


def test_data_returned_to_memory_reads_as_it_was_written_from_plain_memory():
    model = model_with(LARGE)
    assert memory.keep_render_data_on_disk(model)
    pixels = np.asarray(model.tex_data)
    pixels[model.ntexdata // 3] ^= 0xFF  # a page written while on disk: its bytes must survive the return
    memory.evict_render_data(model)
    written = digest(model)
    memory.return_render_data_to_memory(model)
    assert not memory.render_data_on_disk(model)
    middle = mapping_of(pixels.ctypes.data + model.ntexdata // 2)
    assert middle["line"].split()[3:5] == ["00:00", "0"], "an anonymous mapping again"
    assert digest(model) == written
    memory.return_render_data_to_memory(model)  # a second call is a no-op


def test_pages_a_freed_model_left_mapped_from_our_file_count_as_memory_and_no_other_file_does(tmp_path):
    """glibc may place a model where an earlier one, freed inside its heap, left pages mapped from our file:
    they are private memory, so its data can go to disk too; a mapping of any other file is not memory."""
    import mmap as mmap_module

    model = model_with(LARGE)
    assert memory.keep_render_data_on_disk(model)
    start, end = memory._whole_pages(np.asarray(model.tex_data))
    assert "(deleted)" in mapping_of((start + end) // 2)["line"]
    assert memory._plain_memory(start, end)
    assert memory._plain_memory(start - mmap_module.PAGESIZE, end)  # anonymous, then our file: no gap
    other = tmp_path / "other.bin"
    other.write_bytes(b"\0" * (16 * mmap_module.PAGESIZE))
    with other.open("r+b") as f, mmap_module.mmap(f.fileno(), 0, flags=mmap_module.MAP_PRIVATE) as mapped:
        address = np.frombuffer(mapped, dtype=np.uint8).ctypes.data
        assert not memory._plain_memory(address, address + 16 * mmap_module.PAGESIZE)
    memory.return_render_data_to_memory(model)


@pytest.mark.slow
def test_scenes_built_and_closed_one_after_another_all_keep_their_render_data_on_disk(cameras):
    """A worker builds and evicts scenes for hours: each must give its pages back and the next go to disk."""
    from evabench.sim.scene import LiberoScene

    for task in (0, 1, 0):
        scene = LiberoScene("libero_object", task, cameras=cameras)
        model = scene.model  # the scene's close lets go of its environment
        try:
            assert memory.render_data_on_disk(model), f"task {task}"
            array = np.asarray(model.tex_data)
            start = array.ctypes.data
        finally:
            scene.close()
        assert not memory.render_data_on_disk(model)
        assert "(deleted)" not in mapping_of(start + array.nbytes // 2)["line"]
