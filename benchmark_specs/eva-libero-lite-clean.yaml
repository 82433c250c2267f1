# Clean success of a policy on all of LIBERO-Object, with no variation: the
# bar the learned reference policy is held to. Init states 0-9 and 40-49 are
# the ones its demonstrations never used (scripts/train_visuomotor.sh records
# 10-39), so every episode here starts from a scene it has not seen.
# Version 2 (2026-12-21): the stock profile's version 2, under which a clean
# episode is stock LIBERO's frame for frame (observed at robosuite's instant,
# boxes of 4x4 quads); version 1 observed one physics substep later.
# Version 3 (2026-12-22): the stock profile's version 3: sRGB mipmaps computed
# on the CPU and the numerics pinned, so the result replays and re-runs bit for
# bit on any x86-64-v3 CPU.
name: eva-libero-lite-clean
version: 3
seed: 20261214
description: >
  LIBERO-Object, all 10 tasks, 20 init states each, clean scenes only.

render:
  backend: egl
  antialias: false        # as eva-libero-lite and the demonstrations

suites:
  libero_object:
    tasks: all
    init_states: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49]

variations: {}            # none: only the clean phase runs

protocol:
  wait_steps: 10
  clean: {enabled: true}
  # Required by the format, unused without variations.
  random: {episodes_per_task: 1}
  optimized: {population: 2, generations: 1}
  evaluation: {episodes_per_task: 1}
