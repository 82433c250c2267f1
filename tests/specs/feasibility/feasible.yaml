# Feasibility tests: rotations of LIBERO-Spatial task 0's bowl by a few degrees, which leave the task solvable
# (the oracle places the bowl within 70 of the 100 steps), so a policy's Best failures here are feasible.
name: feasible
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
      roll: {low: -5, high: 5, unit: deg}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 0}
  optimized: {population: 2, generations: 1}
  early_stopping: {enabled: false}
  evaluation: {episodes_per_task: 2}
