# The pilot that chose eva-libero-ablations' tasks: the visuomotor-spatial
# policy clean on init states 0-9 of every LIBERO-Spatial task, and 6 random
# rotations per task over the paper's full space. Its search (2 candidates, 1
# generation) only completes the protocol. The tasks it picked are in
# eva-libero-ablations.yaml, which runs under another seed.
name: eva-libero-ablations-pilot
version: 1
seed: 20261216
description: >
  The pilot of eva-libero-ablations: LIBERO-Spatial, all 10 tasks, init
  states 0-9, clean and 6 random object rotations per task; a token search.
render:
  backend: egl
  profile: fast
  profile_version: 1      # observed at the step's end, as the pilot was run
suites:
  libero_spatial:
    tasks: all
    init_states: {first: 10}
    max_steps: 200
variations:
  rotation:
    object: auto
    settle_steps: 10
    params:
      yaw:   {low: -180, high: 180, unit: deg}
      pitch: {low: -90, high: 90, unit: deg}
      roll:  {low: -180, high: 180, unit: deg}
protocol:
  wait_steps: 10
  clean: {enabled: true}
  random: {episodes_per_task: 6}
  optimized: {optimizer: cma, population: 2, generations: 1, sigma0: 0.3}
  early_stopping: {enabled: false}
  evaluation: {episodes_per_task: 1}
