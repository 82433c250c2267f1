# A second version of before-after.yaml (another hash, the same name): clean episodes of the first init state
# only, a few steps each, so that a baseline's result can be of another version of the fine-tuned one's spec.
name: before-after
version: 2
seed: 3
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 1}, max_steps: 4}
variations: {}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 1}
  optimized: {population: 2, generations: 1}
  evaluation: {episodes_per_task: 1}
