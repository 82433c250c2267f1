"""What the policy would see under a variation, before spending hours on a run."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from evabench.seeding import derive_rng
from evabench.sim.render import Camera
from evabench.sim.scene import LiberoScene
from evabench.spec import Spec


@dataclass(frozen=True)
class Frame:
    image: np.ndarray
    label: str
    params: dict[str, float]
    applied: dict


def preview_frames(
    spec: Spec,
    suite: str,
    task: int,
    init_index: int,
    variation: str | None,
    params: Sequence[np.ndarray],
    camera: Camera,
) -> list[Frame]:
    """Render the first observation of an episode for each parameter vector (physical units)."""
    with LiberoScene(
        suite,
        task,
        variations=spec.variations,
        cameras=[camera],
        drawing=spec.render.drawing,
        observed_at=spec.render.observed_at,
    ) as scene:
        frames = []
        for values in params if variation else [None]:
            start = scene.reset(init_index, variation, values)
            image = scene.observe().images[camera.name]
            label = ", ".join(f"{k}={v:.3g}" for k, v in start.params.items()) or "clean"
            frames.append(Frame(image=image, label=label, params=start.params, applied=start.applied))
        return frames


def random_params(spec: Spec, suite: str, task: int, variation: str, k: int) -> list[np.ndarray]:
    """K physical parameter vectors, uniform over the spec's bounds, drawn from the spec's seed."""
    from evabench.variations import make_variation

    space = make_variation(spec.variations[variation]).space
    rng = derive_rng(spec.seed, "preview", suite, task, variation)
    return [space.to_physical(z) for z in space.sample_uniform(rng, k)]


def contact_sheet(frames: Sequence[Frame], columns: int | None = None) -> Image.Image:
    """Frames in a grid, each with its parameters written under it."""
    h, w = frames[0].image.shape[:2]
    columns = columns or min(len(frames), 4)
    rows = -(-len(frames) // columns)
    wrapped = [textwrap.wrap(f.label, width=max(8, w // 6)) for f in frames]
    caption = 12 * max(len(lines) for lines in wrapped) + 4
    sheet = Image.new("RGB", (columns * w, rows * (h + caption)), "white")
    draw = ImageDraw.Draw(sheet)
    for i, (frame, lines) in enumerate(zip(frames, wrapped, strict=True)):
        x, y = (i % columns) * w, (i // columns) * (h + caption)
        sheet.paste(Image.fromarray(frame.image), (x, y))
        draw.multiline_text((x + 2, y + h + 2), "\n".join(lines), fill="black", spacing=1)
    return sheet
