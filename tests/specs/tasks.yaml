# Three tasks of short episodes, for the tests of which worker runs what: patch only, small budgets.
name: tasks
version: 1
seed: 5
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0, 1, 2], init_states: {first: 2}, max_steps: 3}
variations:
  patch:
    image: patches/qr.png
    sha256: 4094b892a9561b5d2594d42176174efa93e45f0f3cda4efbd28a8547349c58da
    params:
      x: {low: -0.25, high: 0.25, unit: m}
      y: {low: -0.3, high: 0.3, unit: m}
protocol:
  wait_steps: 1
  random: {episodes_per_task: 2}
  optimized: {population: 2, generations: 2}
  evaluation: {episodes_per_task: 2}
