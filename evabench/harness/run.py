"""The protocol: Clean, Random, Optimized (CMA-ES) and Best phases, with ablations.

Per suite and task, the clean episodes of the evaluation init states run
first; they are the reference trajectories of the objective. Then, per
(task, variation), one driver walks the protocol: random samples, CMA-ES
generations, distributions at listed generations, the Best evaluation from the
final distribution, the scale-ratio ablation and, where the spec asks, the Top
phase (its k highest-scoring configurations run again). Each ablation arm (the
same search with some settings changed, or random search) has a driver of its
own per (task, variation), from the same clean references; its episodes carry
the arm's name. Drivers are generators that yield batches of episodes; all of
them advance together, so an executor with several workers is kept busy.
Every random draw comes from the spec's seed and the episode's identity. Under
a spec's sequential rule, the phases it names yield a task's episodes up to one
look at a time, in plan order, and end once the outcomes so far decide them.
Under its feasibility check, every episode with a variation asks its worker to
run the oracle there if it fails, and only feasible failures score as failures
(evabench.harness.feasible).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evabench.errors import UserError
from evabench.harness import feasible as feas
from evabench.harness import records as rec
from evabench.harness import signals
from evabench.harness.console import Progress, StatusLine
from evabench.harness.cost import Plan
from evabench.harness.work import EpisodeJob, Outcome
from evabench.search import PlateauStopper, make_optimizer, objective
from evabench.seeding import derive_rng, derive_seed
from evabench.sim import suites as libero_suites
from evabench.spec import Spec
from evabench.variations import make_variation

PHASES = ("clean", "random", "optimized", "ablation-generation", "best", "ablation-scale", "top")
Batch = list[EpisodeJob]
Driver = Generator[Batch, list[dict[str, Any]], None]


@dataclass(frozen=True)
class Selection:
    """--only suite=...,task=...,variation=...: the part of a spec to run."""

    suites: frozenset[str] = frozenset()
    tasks: frozenset[int] = frozenset()
    variations: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, text: str | None, spec: Spec) -> Selection:
        """The selection `text` names; an error for a key, suite, task or variation the spec does not have.

        Every value named must select something: a task some selected suite has, a
        suite with some selected task. So a selection never plans zero episodes.
        """
        if not text:
            return cls()
        parts: dict[str, set[str]] = {"suite": set(), "task": set(), "variation": set()}
        for item in filter(None, (p.strip() for p in text.split(","))):
            name, sep, value = item.partition("=")
            if not sep or name not in parts:
                raise UserError(f"--only: expected suite=, task= or variation= (got '{item}')")
            parts[name].add(value)
        if not any(parts.values()):
            raise UserError(f"--only {text!r}: names nothing (expected e.g. suite=libero_spatial,variation=patch)")
        known_suites, known_vars = {s.name for s in spec.suites}, set(spec.variations)
        for value in sorted(parts["suite"] - known_suites):
            raise UserError(f"--only: suite '{value}' is not in {spec.source.name} ({', '.join(sorted(known_suites))})")
        for value in sorted(parts["variation"] - known_vars):
            raise UserError(
                f"--only: variation '{value}' is not in {spec.source.name} "
                f"({', '.join(sorted(known_vars)) or 'it has none: clean only'})"
            )
        try:
            tasks = frozenset(int(t) for t in parts["task"])
        except ValueError:
            raise UserError("--only: task must be an index") from None
        selection = cls(frozenset(parts["suite"]), tasks, frozenset(parts["variation"]))
        chosen = [s for s in spec.suites if selection.keeps(s.name)]
        for task in sorted(tasks):
            if not any(task in s.tasks for s in chosen):
                has = "; ".join(f"{s.name}: {_indices(s.tasks)}" for s in chosen)
                raise UserError(f"--only: task {task} is not in {spec.source.name} (tasks: {has})")
        for suite in chosen:
            if selection.suites and not any(selection.keeps(suite.name, t) for t in suite.tasks):
                raise UserError(
                    f"--only: suite {suite.name} has none of the tasks selected ({_indices(sorted(tasks))}); "
                    f"its tasks are {_indices(suite.tasks)}"
                )
        return selection

    def keeps(self, suite: str, task: int | None = None, variation: str | None = None) -> bool:
        return (
            (not self.suites or suite in self.suites)
            and (task is None or not self.tasks or task in self.tasks)
            and (variation is None or not self.variations or variation in self.variations)
        )


def _indices(values) -> str:
    return ", ".join(str(v) for v in values)


def job_key(
    phase: str, suite: str, task: int, variation: str | None, generation: int | None, index: int,
    arm: str | None = None,
) -> str:  # fmt: skip
    """An episode's identity: 'phase/suite/task/variation[@arm]/generation/index', sortable by phase."""
    gen = f"g{generation:03d}" if generation is not None else "-"
    label = f"{variation}@{arm}" if arm else variation or "-"
    return f"{PHASES.index(phase)}-{phase}/{suite}/{task:02d}/{label}/{gen}/{index:04d}"


PLAN_TOLERANCE = 1e-9
"""How far (in normalized units) a recorded candidate may be from the one planned now and still be it."""


@dataclass
class SearchLog:
    """What one (task, variation) search did, for the summary."""

    suite: str
    task: int
    variation: str
    arm: str | None = None
    generations: list[dict[str, Any]] = field(default_factory=list)
    final: dict[str, Any] | None = None
    stopped_early_at: int | None = None
    restarted_at: list[int] = field(default_factory=list)
    """The generations after which a search with restarts began again (the plateau rule fired there)."""
    not_applicable: str | None = None


class Campaign:
    """Runs a spec's protocol for one policy; yields records as episodes finish."""

    def __init__(self, spec: Spec, selection: Selection = Selection(), *, done: dict[str, dict] | None = None):
        self.spec = spec
        self.selection = selection
        self.references: dict[tuple[str, int, int], np.ndarray] = {}
        self.logs: list[SearchLog] = []
        self.done = done or {}
        """Records already on disk (a resumed run): their episodes are not run again."""

    # --- planning ---------------------------------------------------------

    def tasks(self) -> list[tuple[Any, int]]:
        return [(s, t) for s in self.spec.suites for t in s.tasks if self.selection.keeps(s.name, t)]

    def variations_for(self, suite: str, task: int) -> list[str]:
        out = []
        for kind in self.spec.variations:
            if not self.selection.keeps(suite, task, kind):
                continue
            if kind == "rotation" and self._rotation_target(suite, task) is None:
                continue
            out.append(kind)
        return out

    def check_selection(self) -> None:
        """Refuse a selected variation that none of the selected tasks has (rotation needs a movable object)."""
        for kind in sorted(self.selection.variations):
            if not any(kind in self.variations_for(s.name, t) for s, t in self.tasks()):
                tasks = "; ".join(f"{s.name} task {t}" for s, t in self.tasks())
                raise UserError(f"--only: variation {kind} applies to none of the tasks selected ({tasks})")

    def _rotation_target(self, suite: str, task: int) -> str | None:
        chosen = self.spec.variations["rotation"].object
        return libero_suites.task_info(suite, task).target_object if chosen == "auto" else chosen

    def plan(self) -> Plan:
        """The episodes and policy steps this campaign plans, at most and at least (evabench.harness.cost)."""
        return Plan.of(self.spec, [(s, t, self.variations_for(s.name, t)) for s, t in self.tasks()])

    def upper_bound(self) -> int:
        return self.plan().episodes

    def job(
        self, suite, task, variation, phase, index, init, *, generation=None, candidate=None, z=None, arm=None
    ) -> EpisodeJob:
        key = job_key(phase, suite.name, task, variation, generation, index, arm)
        params = None
        if z is not None:
            space = make_variation(self.spec.variations[variation]).space
            params = tuple(float(v) for v in space.to_physical(z))
            z = tuple(float(v) for v in np.clip(z, -1, 1))
        return EpisodeJob(
            key=key, suite=suite.name, task=task, init=int(init), variation=variation, phase=phase, index=index,
            seed=derive_seed(self.spec.seed, "episode", key), max_steps=suite.max_steps,
            wait_steps=self.spec.protocol.wait_steps,
            generation=generation, candidate=candidate, z=z, params=params, arm=arm,
            oracle=z is not None and self.spec.protocol.feasibility is not None,
        )  # fmt: skip

    # --- drivers ----------------------------------------------------------

    def clean_driver(self, suite, task) -> Driver:
        yield from self._measure(
            [self.job(suite, task, None, "clean", i, init) for i, init in enumerate(suite.init_states)]
        )

    def _measure(self, batch: Batch) -> Driver:
        """One task's episodes of a phase that measures one rate: all at once, or, where the spec's sequential
        rule covers the phase, in plan order up to each of its looks, until the outcomes so far decide it
        (evabench.harness.sequential; an errored episode counts as a failure). The decision depends on the
        recorded outcomes alone, so every executor, worker count and resumed run makes the same one."""
        sequential = self.spec.protocol.sequential
        if not batch or sequential is None or not sequential.covers(batch[0].phase, batch[0].arm):
            yield batch
            return
        rule, failed, start = sequential.rule, [], 0
        for look in rule.looks(len(batch)):
            results = yield batch[start:look]
            failed += [not r["success"] for r in results]
            start = look
            if rule.stop(failed, len(batch)) is not None:
                return

    def variation_driver(self, suite, task, kind) -> Driver:
        """Random samples, then the spec's own search of one (task, variation)."""
        spec, p = self.spec, self.spec.protocol
        space = make_variation(spec.variations[kind]).space
        inits = suite.init_states
        random_z = [
            space.sample_uniform(derive_rng(spec.seed, "random", suite.name, task, kind, j), 1)[0]
            for j in range(p.random_episodes)
        ]
        yield from self._measure(
            [self.job(suite, task, kind, "random", j, inits[j % len(inits)], z=z) for j, z in enumerate(random_z)]
        )
        yield from self._search(suite, task, kind, None, p.optimized, p.early_stopping)

    def arm_driver(self, suite, task, kind, arm) -> Driver:
        """An ablation arm's search of one (task, variation)."""
        yield from self._search(suite, task, kind, arm.name, arm.optimized, arm.early_stopping)

    def _search(self, suite, task, kind, arm, settings, stopping_settings) -> Driver:
        """Generations of candidates, then the phases that measure what the search found.

        Every search of a (task, variation) draws from the same seeds, the spec's own as before arms existed:
        the same init state for each candidate, and for the same optimizer the same samples until their
        settings make them part. So arms differ by their settings, not by luck, and an arm that only runs
        all generations repeats the spec's search up to where the plateau rule stopped it. An arm's keys
        carry its name. Ablation generations and scale ratios are the spec's own search's.
        """
        spec, p = self.spec, self.spec.protocol
        space = make_variation(spec.variations[kind]).space
        inits = suite.init_states
        log = SearchLog(suite.name, task, kind, arm)
        self.logs.append(log)
        ablations = arm is None
        optimizer = make_optimizer(settings, space.dim, derive_seed(spec.seed, "search", suite.name, task, kind))

        def plateau() -> PlateauStopper:
            return PlateauStopper(stopping_settings.window, stopping_settings.min_delta,
                                  stopping_settings.min_generations, stopping_settings.enabled)  # fmt: skip

        stopper = plateau()
        generations_run = 0
        searched: list[dict[str, Any]] = []
        for g in range(settings.generations):
            if ablations and g in p.ablation_generations:
                yield self._from_distribution(suite, task, kind, "ablation-generation", optimizer.distribution(), g)
            dist = optimizer.distribution()
            x = optimizer.ask()
            batch = []
            for c, z in enumerate(x):
                init = derive_rng(spec.seed, "candidate-init", suite.name, task, kind, g, c).choice(inits)
                batch.append(self.job(suite, task, kind, "optimized", c, init, generation=g, candidate=c, z=z, arm=arm))
            results = yield batch
            searched += results
            fitness = np.array([r["objective"]["value"] for r in results])
            optimizer.tell(x, fitness)
            generations_run = g + 1
            log.generations.append(self._generation_entry(g, dist, space, results))
            if stopper.update(np.array([r["objective"]["normalized"] for r in results])):
                if generations_run < settings.generations and optimizer.restart():
                    log.restarted_at.append(generations_run)
                    stopper = plateau()
                    continue
                log.stopped_early_at = generations_run
                break
        if ablations and generations_run in p.ablation_generations:
            yield self._from_distribution(
                suite, task, kind, "ablation-generation", optimizer.distribution(), generations_run
            )
        final = optimizer.final_distribution()
        if final is None:  # random search: no distribution to sample a Best phase from
            log.final = {"generations": generations_run}
        else:
            log.final = {"generations": generations_run, **self._distribution_entry(final, space)}
            yield from self._measure(self._from_distribution(suite, task, kind, "best", final, None, arm=arm))
        if ablations:
            for i, ratio in enumerate(p.ablation_scale_ratios):
                yield self._from_distribution(suite, task, kind, "ablation-scale", final, i, scale=ratio)
        if p.ablation_top_k:
            yield self._top(suite, task, kind, searched, p.ablation_top_k, arm)

    def _top(self, suite, task, kind, searched, k, arm) -> Batch:
        """The k highest-scoring configurations of a search run again, in turn, on the evaluation init states."""
        ranked = sorted(searched, key=lambda r: (-r["objective"]["value"], r["key"]))[:k]
        inits = suite.init_states
        return [
            self.job(
                suite,
                task,
                kind,
                "top",
                j,
                inits[j % len(inits)],
                candidate=j % len(ranked),
                z=np.array(ranked[j % len(ranked)]["params_normalized"]),
                arm=arm,
            )  # fmt: skip
            for j in range(self.spec.protocol.evaluation_episodes)
        ]

    def _from_distribution(self, suite, task, kind, phase, dist, generation, scale: float = 1.0, arm=None) -> Batch:
        n = self.spec.protocol.evaluation_episodes
        rng = derive_rng(self.spec.seed, phase, suite.name, task, kind, generation)
        z = dist.sample(rng, n, scale)
        inits = suite.init_states
        return [
            self.job(suite, task, kind, phase, j, inits[j % len(inits)], generation=generation, z=z[j], arm=arm)
            for j in range(n)
        ]

    @staticmethod
    def _distribution_entry(dist, space) -> dict[str, Any]:
        half = (np.array(space.high) - np.array(space.low)) / 2
        return {
            **dist.as_dict(),
            "mean_physical": space.to_physical(dist.mean).tolist(),
            "cov_physical": (half[:, None] * dist.cov * half[None, :]).tolist(),
        }

    def _generation_entry(self, g, dist, space, results) -> dict[str, Any]:
        values = [r["objective"]["value"] for r in results]
        entry = {
            "generation": g,
            "sampled_from": self._distribution_entry(dist, space) if dist is not None else None,  # random search: none
            "fitness_median": float(np.median(values)),
            "fitness_best": float(np.max(values)),
            "failures": sum(1 for r in results if not r["success"]),
            "candidates": len(results),
        }
        if self.spec.protocol.feasibility is not None:
            entry["feasible_failures"] = sum(1 for r in results if feas.counts(r))
        return entry

    # --- running ----------------------------------------------------------

    def record(self, job: EpisodeJob, outcome: Outcome) -> dict[str, Any]:
        space_names = None
        if job.variation is not None:
            space_names = make_variation(self.spec.variations[job.variation]).space.names
        record: dict[str, Any] = {
            "key": job.key,
            "suite": job.suite,
            "task": job.task,
            "init": job.init,
            "variation": job.variation,
            "phase": job.phase,
            "generation": job.generation,
            "candidate": job.candidate,
            "index": job.index,
            "seed": job.seed,
            "instruction": libero_suites.task_info(job.suite, job.task).instruction,
            "max_steps": job.max_steps,
            "wait_steps": job.wait_steps,
            "params_normalized": list(job.z) if job.z is not None else None,
            "params": dict(zip(space_names, job.params, strict=True)) if job.params is not None else None,
            "success": outcome.success,
            "error": outcome.error,
            "steps": outcome.steps,
            "actions_sha256": rec.actions_sha256(outcome.actions),
            "actions": outcome.actions.tolist(),
            "states": outcome.states,
            "observations": outcome.observations,
            "eef": rec.downsample(outcome.eef),
            "applied": outcome.applied,
            "objective": None,
            "wall_seconds": round(outcome.wall_seconds, 3),
            "act_seconds": round(outcome.act_seconds, 3),
        }
        if job.arm is not None:  # only then: the records of specs without arms keep their digests
            record["arm"] = job.arm
        if job.oracle:  # likewise: only under a feasibility check
            ran = outcome.oracle is not None
            record["oracle"] = None if outcome.success else feas.entry(outcome.oracle)
            record["oracle_seconds"] = round(outcome.oracle.wall_seconds, 3) if ran else 0.0
        if job.phase != "clean":
            suite = self.spec.suite(job.suite)
            reference = self.references[(job.suite, job.task, job.init)]
            terms = objective(reference, outcome.actions, not outcome.success,
                              self.spec.protocol.failure_weight(suite.max_steps), suite.max_steps,
                              feas.feasible(record))  # fmt: skip
            record["objective"] = terms.as_dict()
        return rec.seal(record)

    def remember(self, record: dict[str, Any]) -> None:
        if record["phase"] == "clean":
            actions = np.array(record["actions"], dtype=np.float64).reshape(-1, 7)
            self.references[(record["suite"], record["task"], record["init"])] = actions

    @staticmethod
    def _check_replay(job: EpisodeJob, record: dict[str, Any]) -> None:
        """A recorded episode must be the one the plan asks for now (same init state and parameters).

        Parameters are compared to PLAN_TOLERANCE: the search's linear algebra (numpy on OpenBLAS, whose
        kernels depend on the CPU) plans the same candidates to about 1e-14 on another CPU, not bit for bit
        (measured: 7e-14 at most over the committed results, recorded with AVX-512, planned without).
        """
        recorded, planned = record["params_normalized"], job.z
        same_params = (recorded is None) == (planned is None) and (
            planned is None or (len(recorded) == len(planned) and np.allclose(recorded, planned, rtol=0,
                                                                               atol=PLAN_TOLERANCE))
        )  # fmt: skip
        if not same_params or (record["init"], record["seed"], record["wait_steps"]) != (
            job.init, job.seed, job.wait_steps
        ):  # fmt: skip
            raise UserError(
                f"cannot resume: recorded episode {job.key} differs from the one planned now "
                "(different evabench, cma or numpy versions?); start a new run"
            )

    def run(self, executor, on_record, progress=None) -> list[dict[str, Any]]:
        """Drive every phase to the end; `on_record` gets each new record as it finishes."""
        all_records: list[dict[str, Any]] = []

        def take(record):
            self.remember(record)
            all_records.append(record)

        clean = [self.clean_driver(s, t) for s, t in self.tasks()]
        self._drive(clean, executor, on_record, take, progress)
        searched = [(s, t, v) for s, t in self.tasks() for v in self.variations_for(s.name, t)]
        variation = [self.variation_driver(s, t, v) for s, t, v in searched]
        variation += [self.arm_driver(s, t, v, arm) for arm in self.spec.protocol.ablation_arms for s, t, v in searched]
        self._drive(variation, executor, on_record, take, progress)
        # A search's log is made when its random episodes are in, which with several workers depends on timing:
        # the summary lists them in the plan's order instead, the same on every executor and in a replay.
        arms = [None, *(arm.name for arm in self.spec.protocol.ablation_arms)]  # as the drivers are made
        plan = [(s.name, t, v, arm) for arm in arms for s, t, v in searched]
        position = {search: n for n, search in enumerate(plan)}
        self.logs.sort(key=lambda log: position[(log.suite, log.task, log.variation, log.arm)])
        return all_records

    def _drive(self, drivers: list[Driver], executor, on_record, take, progress) -> None:
        waiting: dict[int, tuple[Driver, list[str], dict[str, dict]]] = {}
        owner: dict[str, int] = {}

        def advance(i: int, driver: Driver, results: list[dict] | None) -> None:
            while True:
                try:
                    batch = driver.send(results) if results is not None else next(driver)
                except StopIteration:
                    waiting.pop(i, None)
                    return
                keys = [job.key for job in batch]
                got = {}
                for job in batch:
                    if job.key in self.done:
                        record = self.done[job.key]
                        self._check_replay(job, record)
                        take(record)
                        got[job.key] = record
                    else:
                        owner[job.key] = i
                        executor.submit(job)
                if len(got) < len(keys):
                    waiting[i] = (driver, keys, got)
                    return
                results = [got[k] for k in keys]

        for i, driver in enumerate(drivers):
            advance(i, driver, None)
        while waiting:
            job, outcome = executor.next_completed()
            record = self.record(job, outcome)
            on_record(record)
            take(record)
            if progress:
                progress.update(record)
            i = owner.pop(job.key)
            driver, keys, got = waiting[i]
            got[job.key] = record
            if len(got) == len(keys):
                advance(i, driver, [got[k] for k in keys])


class _Filming:
    """The filming progress line (see StatusLine)."""

    def __init__(self):
        self.status = StatusLine()

    def __call__(self, filmed: int, total: int) -> None:
        self.status.show(f"filming each search's worst episode and its clean pair: {filmed}/{total}")


def _film(out: Path, records: list[dict[str, Any]], summary: dict[str, Any], pool, progress: bool) -> list[dict]:
    """The run's strips, filmed by its own workers (see frames.film_worst); a line on stderr for each that failed."""
    from evabench.harness.frames import film_worst

    shown = _Filming() if progress else None
    try:
        index, failures = film_worst(out, records, summary, pool, progress=shown)
    finally:
        if shown:
            shown.status.end()
    for line in failures:
        print(f"warning: {line}; its search has no frames in the summary", file=sys.stderr)
    return index


def run_benchmark(spec_path: Path, submission_path: Path, out: Path, *, resume: bool = False, **options) -> dict:
    """Run a spec's protocol for a submission into `out`; returns the summary (also written there).

    With `resume`, continue the run already in `out`: recorded episodes are kept, not run again. The folder is
    locked for the run's life (files.lock_folder): a second run into it is refused. A fresh folder that this
    call made and that got no run (a bad spec, a policy that does not load) is removed again. SIGTERM stops
    it as Ctrl-C does (evabench.harness.signals): the workers stopped, one line, the folder resumable.
    """
    with signals.terminate_as_interrupt():
        try:
            return _in_folder(spec_path, submission_path, out, resume=resume, **options)
        except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the workers are stopped by now
            message = f"interrupted; {out} keeps every finished episode: continue with --resume"
            raise signals.interrupted(exc, message) from None


def _in_folder(spec_path: Path, submission_path: Path, out: Path, *, resume: bool, **options) -> dict:
    from evabench.files import LOCK_FILE, lock_folder
    from evabench.harness.resume import MANIFEST

    made = not resume and not out.exists()
    if made:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot write the run folder {out}: {exc.strerror or exc}") from None
    if not out.is_dir():  # --resume of nothing: the manifest check says so
        return _run_benchmark(spec_path, submission_path, out, resume=resume, **options)
    lock = lock_folder(out)
    try:
        return _run_benchmark(spec_path, submission_path, out, resume=resume, **options)
    finally:
        if made and not (out / MANIFEST).exists():
            (out / LOCK_FILE).unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                out.rmdir()
        lock.release()


def _run_benchmark(
    spec_path: Path,
    submission_path: Path,
    out: Path,
    *,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    ray_timeout: float | None = None,
    only: str | None = None,
    progress: bool = False,
    argv: list[str] | None = None,
    resume: bool = False,
    frames: bool = True,
) -> dict[str, Any]:
    import datetime as dt
    import json

    from evabench.files import write_atomic
    from evabench.harness import resume as resuming
    from evabench.harness.executors import make_executor
    from evabench.harness.summary import code_version, provenance, summarize
    from evabench.harness.work import WorkerConfig
    from evabench.spec import load_spec
    from evabench.submission import load_submission

    started = dt.datetime.now(dt.UTC)
    code = code_version()  # the code that runs: taken now, not after hours in which the checkout may move on
    spec = load_spec(spec_path)
    if spec.render.pinned:  # the evabench command pinned itself already; a library caller is pinned here
        from evabench.numerics import pin

        pin()
    submission = load_submission(submission_path)
    selection = Selection.parse(only, spec)
    Campaign(spec, selection).check_selection()
    episodes_path = out / "episodes.jsonl"
    manifest = resuming.manifest(spec, submission, only)
    done, repairs = _recorded_before(out, manifest, resume, progress)
    config = WorkerConfig(spec_path=Path(spec_path).resolve(), submission_path=submission.folder)
    # The executor first: one that refuses the policy (or a missing Ray) leaves no run folder behind.
    pool = make_executor(executor, config, workers, address, ray_timeout)
    try:
        sessions = _begin_session(out, manifest, len(done), started, code, repairs, resume)
    except BaseException:
        pool.close()
        raise
    campaign = Campaign(spec, selection, done=done)
    total = campaign.upper_bound()
    if progress:
        print(f"{spec.name} v{spec.version} ({spec.hash[:12]}) x {submission.name}: up to {total} episodes")
    writer = rec.RecordWriter(episodes_path)
    display = Progress(total, already=len(done)) if progress else None
    interrupted = False

    def write(record: dict[str, Any]) -> None:
        try:
            writer.write(record)
        except OSError as exc:
            raise _cannot_write(exc, episodes_path) from None

    try:
        try:
            records = campaign.run(pool, write, display)
        finally:
            writer.close()
            if display:
                display.finish()
        rec.write_sorted(episodes_path, records)
        summary = summarize(
            records,
            spec,
            submission,
            campaign.logs,
            provenance(spec, argv or [], started, executor, workers, code, sessions),
        )
        if frames and campaign.logs:
            summary["frames"] = _film(out, records, summary, pool, progress)
        if progress:
            print(f"scenes built per worker: {', '.join(str(n) for n in pool.builds())}")
        if resume:  # a labelled run keeps its labels' section where they still cover its failed Best episodes
            from evabench.audit.feasibility import carry_over

            note = carry_over(out, records, summary)
            if note:
                print(f"note: {note}")
    except KeyboardInterrupt:
        interrupted = True
        raise
    except OSError as exc:  # a full disk while rewriting, filming or labelling: named, nothing half-written
        if exc.filename is None:
            raise
        raise _cannot_write(exc) from None
    finally:
        with signals.deferred():  # a second Ctrl-C waits until the workers are stopped
            pool.close(interrupted)
    try:
        write_atomic(out / "summary.json", json.dumps(summary, indent=1, sort_keys=True) + "\n")
    except OSError as exc:
        raise _cannot_write(exc) from None
    return summary


def _recorded_before(
    out: Path, manifest: dict[str, Any], resume: bool, progress: bool
) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """The episodes `out` holds already, by key, and what was mended to read them (a torn last line dropped);
    nothing when the run is new, and a refusal when it is new but `out` holds a run."""
    from evabench.harness import resume as resuming

    episodes_path = out / "episodes.jsonl"
    if not resume:
        if (out / resuming.MANIFEST).exists() or (episodes_path.exists() and episodes_path.stat().st_size > 0):
            raise UserError(f"{out} already holds a run; continue it with --resume or choose another --out")
        return {}, []
    resuming.check_unchanged(out, manifest)
    done, torn = resuming.read_for_resume(episodes_path)
    repairs = []
    if torn:  # said whatever --quiet asks, and recorded in the session
        repairs.append(f"dropped the torn last line of episodes.jsonl ({torn} bytes): its episode runs again")
        print(f"note: {out}: {repairs[-1]}", file=sys.stderr)
    if progress:
        print(f"resuming {out}: {len(done)} episodes recorded")
    return done, repairs


def _begin_session(
    out: Path, manifest: dict[str, Any], recorded: int, started, code: dict[str, Any], repairs: list[str], resume: bool
) -> list[dict[str, Any]]:
    """Write a new run's manifest and record this invocation's session; returns every session. A resumed run
    recorded so far on another CPU model is warned about: its episodes may differ in their last digits."""
    from evabench.harness import resume as resuming

    if not resume:
        try:
            resuming.write_manifest(out, manifest)
        except OSError as exc:
            raise UserError(f"cannot write the run folder {out}: {exc.strerror or exc}") from None
    try:
        sessions = resuming.begin_session(out, recorded, started, code, repairs)
    except OSError as exc:
        raise _cannot_write(exc) from None
    if resume:
        from evabench.numerics import numbers_class

        here = numbers_class(sessions[-1])
        elsewhere = resuming.other_cpus(sessions[:-1], here)
        if elsewhere:
            print(
                f"warning: {out} was recorded so far on {' and '.join(repr(c) for c in elsewhere)}, and this machine "
                f"is {here!r}: its episodes may differ from theirs in their last digits, and `evabench "
                "verify` will compare outcomes only",
                file=sys.stderr,
            )
    return sessions


def _cannot_write(exc: OSError, path: Path | None = None) -> UserError:
    """The one line for a run that could not write a file (a full disk): which, why, and how to go on. Every file
    is written whole or not at all (files.atomic_file), so the folder resumes."""
    return UserError(
        f"cannot write {path or exc.filename}: {exc.strerror or exc}; the episodes recorded so far are intact, "
        "continue with --resume once there is room"
    )
