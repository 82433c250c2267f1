# The Eva-VLA paper's ablations on its ablation suite and variation
# (LIBERO-Spatial, object rotation: the step-size table and the early-stopping
# table, the failure rate against generation and against the scale of the
# final distribution), and what the paper does not measure: random search at
# the same episode budget as CMA-ES, and the k best configurations of each
# search re-run.
#
# Chosen for the visuomotor-spatial reference on this 2-core CPU, by a pilot
# run (clean init states 0-9, 6 random rotations per task, 2026-12-16, under
# another seed, so the Random phase here is not the sample the tasks were
# chosen on):
# - tasks 1, 2 and 6 are the ones where the policy is good clean (10/10,
#   10/10, 9/10) and random rotations leave room (it failed 2, 1 and 3 of 6);
#   on the others it fails clean half the time or more (tasks 0, 4, 5) or
#   random rotations beat it in 4 or 5 of 6 (tasks 3, 7, 8, 9);
# - the paper's full rotation space, so that the search, not the bounds, finds
#   what beats the policy;
# - a search of 6 candidates for at most 10 generations (the paper: 10 for
#   50), 10 random rotations and 6 evaluation episodes per task, and the
#   plateau rule's window and minimum scaled to that budget. The whole spec is
#   at most 1,500 episodes, so that it finishes inside one working session on
#   this machine (about 2 hours with 2 workers): its disk does not outlive a
#   session, and a first version at 8 candidates x 20 generations (3,654
#   episodes, about 6 hours) was lost with it part way.
# Version 2 (2026-12-25): the fast profile's current version (3) instead of
# version 1: the observation taken at robosuite's instant (version 1 took it
# one physics substep later), sRGB mipmaps computed on the CPU and the
# numerics pinned, so that the result replays bit for bit on any x86-64-v3
# CPU (version 1's record kept clean actions only, to 12 decimals).
name: eva-libero-ablations
version: 2
seed: 20261217
description: >
  LIBERO-Spatial tasks 1, 2 and 6, init states 0-9 (never in the
  visuomotor-spatial policy's demonstrations), object rotation over the
  paper's full space; drawn with the fast render profile. CMA-ES with
  learning-rate adaptation (6 candidates, at most 10 generations, early
  stopping) beside the paper's ablation arms (fixed small, medium and large
  step sizes; all generations) and random search at the same budget, each
  search's 3 best configurations re-run, and the failure rate against
  generation and scale ratio.

render:
  backend: egl
  profile: fast

suites:
  libero_spatial:
    tasks: [1, 2, 6]
    init_states: {first: 10}
    # LIBERO's limit is 220; the policy's clean successes took at most 184
    # steps in the pilot, and a failing episode runs to the limit.
    max_steps: 200

variations:
  rotation:
    object: auto          # the black bowl the instruction names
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
    lr_adapt: true        # the method: CMA-ES with learning-rate adaptation
    population: 6
    generations: 10
    sigma0: 0.3
    mu0: 0.0
  early_stopping: {enabled: true, window: 3, min_delta: 0.02, min_generations: 5}
  objective: {failure_weight: auto, alignment: truncate}
  evaluation: {episodes_per_task: 6}
  ablations:
    generations: [0, 2, 4, 6, 8, 10]
    scale_ratios: [1, 3, 10]
    top_k: 3
    arms:
      # pycma with its step size held at sigma0 (the covariance's shape still adapts)
      fixed-small:  {optimizer: cma, adapt_sigma: false, sigma0: 0.1, paper: fixed sigma (small)}
      fixed-medium: {optimizer: cma, adapt_sigma: false, sigma0: 0.3, paper: fixed sigma (medium)}
      fixed-large:  {optimizer: cma, adapt_sigma: false, sigma0: 0.9, paper: fixed sigma (large)}
      all-generations: {early_stopping: {enabled: false}, paper: fixed generations (t_max = 50)}
      # uniform samples at the same population x generations: the equal-budget baseline
      random-search: {optimizer: random, early_stopping: {enabled: false}}
