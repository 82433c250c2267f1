# The ablation spec's searches with the oracle's feasibility check inside them
# (issue 26 item 1), measured against the ablation's own post-hoc labels
# (leaderboard/eva-libero-ablations/visuomotor-spatial, `evabench
# feasibility`): there the searches converged mostly on configurations the
# oracle cannot solve either, so its Best measured impossible tasks more than
# the policy. Here a candidate's failure counts toward the objective only
# where the oracle succeeds at the same configuration.
# - The same tasks, init states, rotation space, profile, seed and counts as
#   eva-libero-ablations, so Clean and Random are that run's episodes and each
#   search's first generation is its first generation.
# - Three of its searches: the method (CMA-ES with learning-rate adaptation
#   and the plateau rule), CMA-ES at a fixed step size of 0.3 (the ablation's
#   strongest arm) and random search at the same budget. The other arms and the
#   generation and scale curves are left out, to fit one working session
#   on this 2-core CPU.
name: eva-libero-ablations-in-search
version: 1
seed: 20261217
description: >
  LIBERO-Spatial tasks 1, 2 and 6, init states 0-9, object rotation over the
  paper's full space, fast render profile; the oracle's feasibility check
  inside every search. CMA-ES with learning-rate adaptation (6 candidates, at
  most 10 generations, early stopping) beside CMA-ES at a fixed step size of
  0.3 and random search at the same budget, each search's 3 best
  configurations re-run.

render:
  backend: egl
  profile: fast

suites:
  libero_spatial:
    tasks: [1, 2, 6]
    init_states: {first: 10}
    max_steps: 200

variations:
  rotation:
    object: auto
    settle_steps: 10
    params:
      yaw:   {low: -180, high: 180, unit: deg}
      pitch: {low: -90,  high: 90,  unit: deg}
      roll:  {low: -180, high: 180, unit: deg}

protocol:
  wait_steps: 10
  clean: {enabled: true}
  random: {episodes_per_task: 10}
  optimized:
    optimizer: cmaes
    lr_adapt: true
    population: 6
    generations: 10
    sigma0: 0.3
    mu0: 0.0
  early_stopping: {enabled: true, window: 3, min_delta: 0.02, min_generations: 5}
  feasibility: {}
  objective: {failure_weight: auto, alignment: truncate}
  evaluation: {episodes_per_task: 6}
  ablations:
    top_k: 3
    arms:
      fixed-medium: {optimizer: cma, adapt_sigma: false, sigma0: 0.3, paper: fixed sigma (medium)}
      random-search: {optimizer: random, early_stopping: {enabled: false}}
