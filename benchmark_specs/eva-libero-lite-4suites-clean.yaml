# Clean success of one instruction-conditioned policy on all 40 tasks of LIBERO's
# four suites, with no variation: the bar the four-suite reference is held to
# (issue: at least 60% on Spatial, Object and Goal, 30% on LIBERO-10). The same
# seed, suites, init states (0-9, which its demonstrations never used) and
# drawing as eva-libero-lite-4suites, so these episodes are that spec's clean
# phase, and one can be run before the other.
name: eva-libero-lite-4suites-clean
version: 1
seed: 20261221
description: >
  LIBERO-Spatial, -Object, -Goal and -10, all 10 tasks each, init states 0-9,
  clean scenes only, LIBERO's step limit per suite. Drawn with the fast render
  profile.

render:
  backend: egl
  profile: fast

suites:
  libero_spatial: {tasks: all, init_states: {first: 10}}
  libero_object: {tasks: all, init_states: {first: 10}}
  libero_goal: {tasks: all, init_states: {first: 10}}
  libero_10: {tasks: all, init_states: {first: 10}}

variations: {}            # none: only the clean phase runs

protocol:
  wait_steps: 10
  clean: {enabled: true}
  # Required by the format, unused without variations.
  random: {episodes_per_task: 1}
  optimized: {population: 2, generations: 1}
  evaluation: {episodes_per_task: 1}
