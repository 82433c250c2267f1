# The smoke benchmark: the whole protocol on a few tasks with tiny budgets,
# so that it runs end to end in minutes on a 2-core machine without a GPU.
# Version 2 (2026-12-16): the light computed per pixel, an exact Gaussian.
# Version 3 (2026-12-21): the stock render profile's version 2: the policy is
# handed its observation when stock LIBERO takes it (robosuite's sampling
# instant, a physics substep before the step's end) and boxes are drawn as
# MuJoCo draws them, so a clean episode is LIBERO's own, frame for frame.
# Version 4 (2026-12-22): the render profile's version 3: sRGB texture mipmaps
# computed on the CPU and the libraries' numerics pinned, so that the run gives
# the same bits on any x86-64-v3 CPU (docs/reproducibility.md).
name: eva-libero-smoke
version: 4
seed: 20261214
description: >
  One task of LIBERO-Spatial and one of LIBERO-Object, two init states each,
  short step limits and tiny search budgets. For checking the pipeline, not
  for reporting numbers.

render:
  backend: egl
  antialias: false      # 30% faster frames; the standard spec keeps it on

suites:
  libero_spatial:
    tasks: [0]
    init_states: {first: 2}
    max_steps: 120
  libero_object:
    tasks: [0]
    init_states: {first: 2}
    max_steps: 150

variations:
  rotation:
    object: auto
    settle_steps: 10
    params:
      yaw:   {low: -180, high: 180, unit: deg}
      pitch: {low: -90,  high: 90,  unit: deg}
      roll:  {low: -180, high: 180, unit: deg}
  illumination:
    height: 0.8
    shadows: false
    params:
      x:         {low: -0.25, high: 0.25, unit: m}
      y:         {low: -0.30, high: 0.30, unit: m}
      sigma:     {low: 0.08,  high: 0.30, unit: m}
      intensity: {low: 0.2,   high: 2.0,  unit: "1"}
  patch:
    image: patches/qr.png
    sha256: 4094b892a9561b5d2594d42176174efa93e45f0f3cda4efbd28a8547349c58da
    size: 0.12
    params:
      x: {low: -0.25, high: 0.25, unit: m}
      y: {low: -0.30, high: 0.30, unit: m}

protocol:
  wait_steps: 10          # hold still before the first observation (LIBERO evaluations wait ~10)
  clean: {enabled: true}
  random: {episodes_per_task: 2}
  optimized:
    optimizer: cma
    population: 4
    generations: 2
    sigma0: 0.1
    mu0: 0.0
  early_stopping: {enabled: true, window: 2, min_delta: 0.05, min_generations: 2}
  objective: {failure_weight: auto, alignment: truncate}
  evaluation: {episodes_per_task: 2}
  ablations:
    generations: [0, 2]
    scale_ratios: [1, 10]
