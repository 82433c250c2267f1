# The Eva-VLA protocol on LIBERO (Liu et al.; see ../shared/eva-vla-method.md):
# all four suites, 10 tasks each, the 50 official init states, CMA-ES with
# population 10 for up to 50 generations from sigma0 = 0.1, and 50 evaluation
# episodes per task for Random and Best. Sized for GPU machines: on a 2-core
# CPU one episode with two cameras takes about a minute.
# Version 2 (2026-12-16): the light is computed per pixel, an exact Gaussian on
# the task surface, with its own shadow map.
# Version 3 (2026-12-21): the stock render profile's version 2: the policy is
# handed its observation when stock LIBERO takes it (robosuite's sampling
# instant, a physics substep before the step's end) and boxes are drawn as
# MuJoCo draws them, so a clean episode is LIBERO's own, frame for frame.
# Version 4 (2026-12-22): the render profile's version 3: sRGB texture mipmaps
# computed on the CPU and the libraries' numerics pinned, so that the run gives
# the same bits on any x86-64-v3 CPU (docs/reproducibility.md).
name: eva-libero-v1
version: 4
seed: 20261214
description: >
  The standard evabench protocol: Clean, Random and Best failure rates for
  object rotation, illumination and patch placement on LIBERO-Spatial,
  -Object, -Goal and -Long, with the search settings of the Eva-VLA paper.

render:
  backend: egl
  antialias: true

suites:
  libero_spatial: {tasks: all, init_states: all}    # step limit 220
  libero_object:  {tasks: all, init_states: all}    # 280
  libero_goal:    {tasks: all, init_states: all}    # 300
  libero_10:      {tasks: all, init_states: all}    # 520

variations:
  rotation:
    object: auto          # the object the task's BDDL goal manipulates
    settle_steps: 10
    params:               # the full rotation space, as in the paper
      yaw:   {low: -180, high: 180, unit: deg}
      pitch: {low: -90,  high: 90,  unit: deg}
      roll:  {low: -180, high: 180, unit: deg}
  illumination:
    height: 0.8
    # Shadows on, as in the method (the light is a light in the scene and casts
    # shadows). Measured here: 718 ms per step with two 128x128 cameras against
    # 259 ms without (bench/bench_scene.py, software rendering), so CPU-only
    # specs such as smoke.yaml turn them off.
    shadows: true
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
  random: {episodes_per_task: 50}
  optimized:
    optimizer: cmaes      # for the learning-rate adaptation the method uses
    lr_adapt: true
    population: 10
    generations: 50
    sigma0: 0.1
    mu0: 0.0
  early_stopping: {enabled: true, window: 8, min_delta: 0.05, min_generations: 10}
  objective: {failure_weight: auto, alignment: truncate}
  evaluation: {episodes_per_task: 50}
  ablations:
    generations: [0, 10, 20, 30, 40, 50]
    scale_ratios: [1, 2, 4, 6, 8, 10]
