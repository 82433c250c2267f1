# Short episodes of one task for the batching tests: every phase, rotation only (no asset files).
name: batching
version: 1
seed: 11
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 2}, max_steps: 7}
variations:
  rotation:
    settle_steps: 2
    params:
      yaw: {low: -180, high: 180, unit: deg}
      pitch: {low: -90, high: 90, unit: deg}
      roll: {low: -180, high: 180, unit: deg}
protocol:
  wait_steps: 1
  random: {episodes_per_task: 2}
  optimized: {population: 4, generations: 2}
  evaluation: {episodes_per_task: 2}
