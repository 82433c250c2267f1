# Feasibility inside the search (protocol.feasibility): LIBERO-Spatial task 0's bowl rolled anywhere from upright
# to upside down, so that some failures leave the task solvable (the oracle places the bowl) and others do not.
name: in-search
version: 1
seed: 5
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 2}, max_steps: 100}
variations:
  rotation:
    settle_steps: 10
    params:
      yaw: {low: -10, high: 10, unit: deg}
      pitch: {low: -5, high: 5, unit: deg}
      roll: {low: -180, high: 180, unit: deg}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 4}
  optimized: {population: 3, generations: 1}
  early_stopping: {enabled: false}
  evaluation: {episodes_per_task: 2}
  feasibility: {}
