# Feasibility tests: the bowl of LIBERO-Spatial task 0 turned upside down (roll 170-180 degrees). The oracle
# takes a bowl from above and cannot pick it up so (measured: 0 of 2 init states in 300 steps), so every Best
# failure here is infeasible.
name: infeasible
version: 1
seed: 6
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 2}, max_steps: 100}
variations:
  rotation:
    settle_steps: 10
    params:
      yaw: {low: -10, high: 10, unit: deg}
      pitch: {low: -5, high: 5, unit: deg}
      roll: {low: 170, high: 180, unit: deg}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 0}
  optimized: {population: 2, generations: 1}
  early_stopping: {enabled: false}
  evaluation: {episodes_per_task: 2}
