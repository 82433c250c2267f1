# Before-and-after tests: two oracles that fail in different named episodes run this spec, so their outcomes
# differ episode by episode. LIBERO-Spatial task 0 with its bowl turned by a few degrees, or under a light,
# which the oracle (blind to light) still solves within the step limit, in about 67 steps.
name: before-after
version: 1
seed: 3
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 3}, max_steps: 80}
variations:
  rotation:
    settle_steps: 2
    params:
      yaw: {low: -10, high: 10, unit: deg}
      pitch: {low: -5, high: 5, unit: deg}
      roll: {low: -5, high: 5, unit: deg}
  illumination:
    height: 0.8
    shadows: false
    params:
      x: {low: -0.25, high: 0.25, unit: m}
      y: {low: -0.30, high: 0.30, unit: m}
      sigma: {low: 0.08, high: 0.30, unit: m}
      intensity: {low: 0.2, high: 2.0, unit: "1"}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 4}
  optimized: {population: 2, generations: 1}
  early_stopping: {enabled: false}
  evaluation: {episodes_per_task: 2}
