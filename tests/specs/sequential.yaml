# The tiny protocol under a sequential rule (protocol.sequential): two tasks, patch only, 8 Random and 8 Best
# episodes a task, looked at every 2 from 2. A task that never or always fails stops after 6 (0 of 6: [0, 0.53]).
name: sequential
version: 1
seed: 7
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0, 1], init_states: {first: 2}, max_steps: 6}
variations:
  patch:
    image: patches/qr.png
    sha256: 4094b892a9561b5d2594d42176174efa93e45f0f3cda4efbd28a8547349c58da
    params:
      x: {low: -0.25, high: 0.25, unit: m}
      y: {low: -0.3, high: 0.3, unit: m}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 8}
  optimized: {population: 3, generations: 1}
  evaluation: {episodes_per_task: 8}
  sequential: {phases: [random, best], width: 0.6, alpha: 0.05, min_episodes: 2, block: 2}
