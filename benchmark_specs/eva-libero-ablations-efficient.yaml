# A cheaper row on the ablation spec's tasks (issue 26 item 5): what the
# committed ablation (leaderboard/eva-libero-ablations/visuomotor-spatial)
# measured, put to use.
# - CMA-ES with its step size held at 0.3: in the ablation's first version the
#   fixed-medium arm (Best 88.9%) beat the method's learning-rate adaptation
#   (61.1%); re-recorded (version 2) it is 55.6% against 50.0%, inside each
#   other's intervals. Random search matched CMA-ES at an equal budget but
#   keeps no distribution for the Best phase, so it can only be an arm.
# - A third of the search: 3 generations of 6 candidates a task (18), where the
#   paper's protocol there plans up to 10 (60).
# - Feasibility inside the search: a candidate's failure counts only where the
#   privileged oracle solves the same configuration, so Best is the worst
#   feasible configuration found; the ablation's Best was 7 of 11 infeasible
#   in its first version, 4 of 9 in its second.
# - No ablation phases: this is a leaderboard row, not the ablation.
# Everything else (tasks, init states, space, profile and its version, clean,
# random and evaluation counts, step limit) is the ablation spec's, so that the
# two rows' Clean and Random are the same episodes and Best (feasible) is
# compared on equal terms.
# Version 2 (2026-12-25): the fast profile's current version (3), as the
# ablation's version 2, instead of version 1.
name: eva-libero-ablations-efficient
version: 2
seed: 20261217
description: >
  LIBERO-Spatial tasks 1, 2 and 6, init states 0-9, object rotation over the
  paper's full space, fast render profile (as the ablation).
  CMA-ES at a fixed step size of 0.3, 6 candidates for 3 generations, with the
  oracle's feasibility check inside the search; its final distribution
  sampled 6 times a task.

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
    optimizer: cma        # pycma, its step size held at sigma0 (the covariance's shape still adapts)
    adapt_sigma: false
    sigma0: 0.3
    mu0: 0.0
    population: 6
    generations: 3
  early_stopping: {enabled: false}
  feasibility: {}
  objective: {failure_weight: auto, alignment: truncate}
  evaluation: {episodes_per_task: 6}
