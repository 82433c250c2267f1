# The tiny protocol with ablation arms and a Top phase: a fixed step size, random search, no early stopping.
name: arms
version: 1
seed: 7
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 2}, max_steps: 6}
variations:
  patch:
    image: patches/qr.png
    sha256: 4094b892a9561b5d2594d42176174efa93e45f0f3cda4efbd28a8547349c58da
    params:
      x: {low: -0.25, high: 0.25, unit: m}
      y: {low: -0.3, high: 0.3, unit: m}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 2}
  optimized: {population: 3, generations: 2}
  evaluation: {episodes_per_task: 2}
  ablations:
    generations: [0]
    top_k: 2
    arms:
      fixed-large: {adapt_sigma: false, sigma0: 0.6, paper: fixed sigma (large)}
      all-generations: {early_stopping: {enabled: false}}
      random-search: {optimizer: random}
