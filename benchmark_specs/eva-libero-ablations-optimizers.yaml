# Optimizers beside CMA-ES at equal budgets (issue 26 item 2), on the
# ablation spec's tasks, variation and search space (eva-libero-ablations:
# LIBERO-Spatial tasks 1, 2 and 6, object rotation over the paper's full
# space, the visuomotor-spatial reference). The spec's own search is the
# method's (CMA-ES with learning-rate adaptation and early stopping); each arm
# searches the same 6 candidates for all 10 generations, so every arm spends
# 60 episodes a task, and re-runs its 3 best configurations:
# - cma-fixed: CMA-ES with the paper's medium fixed step size (pycma);
# - random-search: uniform samples over the box;
# - tpe: Optuna's tree-structured Parzen estimator (multivariate, constant liar);
# - gp: Optuna's Gaussian-process Bayesian optimization;
# - cma-restarts: pycma's CMA-ES (step size adapted) that begins again from a
#   fresh mean where a shorter plateau rule fires (at the earliest after 4
#   generations), at most twice, within the same 10 generations.
# Every search checks feasibility inside it (protocol.feasibility, as
# eva-libero-ablations-in-search does): a candidate's failure counts toward
# the objective only where the privileged oracle succeeds at the same
# configuration, so each arm is measured on the failures that are the
# policy's: Best (feasible), Top, and the candidates to the first feasible
# failure. Drawn with the fast profile's current version (3), as the committed
# in-search result was: its Clean, Random, the method's and random search's
# episodes are expected to be that result's bit for bit, and cma-fixed is its
# fixed-medium run carried on to all 10 generations.
name: eva-libero-ablations-optimizers
version: 1
seed: 20261217
description: >
  LIBERO-Spatial tasks 1, 2 and 6, init states 0-9, object rotation over the
  paper's full space; drawn with the fast render profile; the oracle's
  feasibility check inside every search. CMA-ES with
  learning-rate adaptation (6 candidates, at most 10 generations, early
  stopping) beside five searches at the same budget of 60 candidates a task:
  CMA-ES with a fixed step size, random search, Optuna's TPE and its
  Gaussian-process sampler, and CMA-ES with restarts, each search's 3 best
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
      cma-fixed:     {optimizer: cma, adapt_sigma: false, sigma0: 0.3, early_stopping: {enabled: false}}
      random-search: {optimizer: random, early_stopping: {enabled: false}}
      tpe:           {optimizer: tpe, early_stopping: {enabled: false}}
      gp:            {optimizer: gp, early_stopping: {enabled: false}}
      cma-restarts:  {optimizer: cma, restarts: 2, early_stopping: {window: 2, min_delta: 0.02, min_generations: 4}}
