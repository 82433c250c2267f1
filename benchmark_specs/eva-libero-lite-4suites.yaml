# The lite protocol over the whole of LIBERO's four suites (all 40 tasks), for a single
# instruction-conditioned policy: the paper's Table 1 layout, at the lite search budget.
# Init states 0-9 of each task are the ones the four-suite reference's demonstrations
# never used (scripts/train_visuomotor.sh records 10-39), so every episode starts from
# a scene it has not seen; its Clean column is that policy's clean success on them.
# Drawn with the fast render profile, as its demonstrations were.
name: eva-libero-lite-4suites
version: 1
seed: 20261221
description: >
  LIBERO-Spatial, -Object, -Goal and -10, all 10 tasks each, init states 0-9.
  Clean, Random and Best failure rates for object rotation, illumination and
  patch placement; CMA-ES with 4 candidates for 3 generations per task and
  variation; LIBERO's step limit per suite. Drawn with the fast render profile.

render:
  backend: egl
  profile: fast

suites:
  libero_spatial: {tasks: all, init_states: {first: 10}}
  libero_object: {tasks: all, init_states: {first: 10}}
  libero_goal: {tasks: all, init_states: {first: 10}}
  libero_10: {tasks: all, init_states: {first: 10}}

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
