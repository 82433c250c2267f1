# eva-libero-lite (version 3) drawn with the fast render profile: the same
# seed, suites, variations and budgets, so clean and random episodes pair one
# for one with the lite spec's (same init states, same parameters) and only the
# drawing differs (no anti-aliasing, no mirror reflections, meshes clustered at
# 3 mm, boxes of 4x4 quads; physics is the same). What the profile changes in
# a policy's failure rates is the difference between the two specs' results.
# Version 2 (2026-12-25): the fast profile's current version (3) instead of
# version 1: the observation taken at robosuite's instant (version 1 took it
# one physics substep later), sRGB mipmaps computed on the CPU and the
# numerics pinned, so that the result re-runs bit for bit on any x86-64-v3
# CPU; it pairs with eva-libero-lite version 3.
name: eva-libero-lite-fast
version: 2
seed: 20261214
description: >
  LIBERO-Object, all 10 tasks, init states 0-9 (never in the visuomotor
  policy's demonstrations). Clean, Random and Best failure rates for object
  rotation, illumination and patch placement; CMA-ES with 4 candidates for
  3 generations per task and variation; 200 steps per episode. Drawn with
  the fast render profile.

render:
  backend: egl
  profile: fast

suites:
  libero_object:
    tasks: all
    init_states: {first: 10}
    # LIBERO's limit is 280; both reference policies finish a clean episode in
    # about 100 to 115 steps, and a failing episode runs to the limit, so 200
    # keeps their margin and costs 30% less where the search makes them fail.
    max_steps: 200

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
    shadows: false        # shadows double the cost of a frame here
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
  wait_steps: 10
  clean: {enabled: true}
  random: {episodes_per_task: 4}
  optimized:
    optimizer: cma
    population: 4
    generations: 3
    sigma0: 0.3           # with 3 generations, the paper's 0.1 would barely leave the centre
    mu0: 0.0
  early_stopping: {enabled: false}   # 3 generations leave nothing to stop early
  objective: {failure_weight: auto, alignment: truncate}
  evaluation: {episodes_per_task: 4}
