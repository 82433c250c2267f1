"""Ablation arms (other searches beside a spec's own) and the Top phase, on a tiny spec with a state-only toy."""

import dataclasses
import json
import shutil
from collections import Counter

import numpy as np
import pytest
import yaml

from evabench.errors import SpecError
from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from evabench.harness.summary import _first_failure
from evabench.search import make_optimizer
from evabench.spec import OptimizerSettings, load_spec
from tests.helpers import GOOD, REPO, comparable

ARMS = REPO / "tests" / "specs" / "arms.yaml"


def write_variant(tmp_path, edit, name="variant.yaml"):
    """The arms spec with `edit` applied to its mapping, written beside a copy of its patch image."""
    shutil.copytree(ARMS.parent / "patches", tmp_path / "patches", dirs_exist_ok=True)
    raw = yaml.safe_load(ARMS.read_text())
    edit(raw)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def arms_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("arms")
    summary = run_benchmark(ARMS, GOOD, out, frames=False)
    return out, summary, list(rec.read_records(out / "episodes.jsonl"))


# --- the spec ------------------------------------------------------------


def test_an_arm_is_the_specs_own_search_with_its_settings_changed():
    spec = load_spec(ARMS)
    fixed, every, random = spec.protocol.ablation_arms
    own = spec.protocol.optimized
    assert (fixed.name, fixed.optimized.adapt_sigma, fixed.optimized.sigma0) == ("fixed-large", False, 0.6)
    assert fixed.paper == "fixed sigma (large)" and fixed.early_stopping.enabled
    assert not every.early_stopping.enabled and every.optimized == own
    assert (fixed.optimized.population, fixed.optimized.generations) == (own.population, own.generations)
    assert random.optimized.optimizer == "random" and random.early_stopping == spec.protocol.early_stopping
    assert spec.protocol.ablation_top_k == 2


def test_specs_without_arms_keep_their_hash():
    """Hashes of the committed specs, as their results record them: the new settings must not enter them."""
    for name in ("eva-libero-lite", "eva-libero-lite-fast", "eva-libero-lite-clean"):
        for result in (REPO / "leaderboard" / name).iterdir():
            run = json.loads((result / "run.json").read_text())
            assert load_spec(REPO / "benchmark_specs" / f"{name}.yaml").hash == run["spec_hash"], result


def test_the_optimizers_spec_gives_every_arm_the_same_budget_on_the_ablation_specs_tasks():
    """eva-libero-ablations-optimizers: CMA-ES with a fixed step, random search, TPE and GP each search all 10
    generations of 6 candidates a task (no early stopping), and CMA-ES with restarts spends them over up to three
    runs; each re-runs its 3 best, on eva-libero-ablations' tasks, init states, variation and bounds, under the
    current fast profile."""
    from evabench.harness.run import Campaign

    spec = load_spec(REPO / "benchmark_specs" / "eva-libero-ablations-optimizers.yaml")
    ablations = load_spec(REPO / "benchmark_specs" / "eva-libero-ablations.yaml")
    assert (spec.suites, spec.variations, spec.seed) == (ablations.suites, ablations.variations, ablations.seed)
    assert spec.protocol.optimized == ablations.protocol.optimized  # the method's search, as there
    assert {a.name: a.optimized.optimizer for a in spec.protocol.ablation_arms} == {
        "cma-fixed": "cma", "random-search": "random", "tpe": "tpe", "gp": "gp", "cma-restarts": "cma"}  # fmt: skip
    *others, restarts = spec.protocol.ablation_arms
    assert all(not a.early_stopping.enabled for a in others)
    assert restarts.optimized.restarts == 2 and restarts.optimized.adapt_sigma and restarts.early_stopping.enabled
    assert (spec.render.profile, spec.render.profile_version, spec.render.observed_at) == ("fast", 3, "robosuite")
    in_search = load_spec(REPO / "benchmark_specs" / "eva-libero-ablations-in-search.yaml")
    assert spec.protocol.feasibility == in_search.protocol.feasibility is not None  # the oracle inside every search
    plan = Campaign(spec).plan()
    arms = {row: plan.most[row].episodes for row in plan.most if row.startswith("optimized@")}
    names = ("cma-fixed", "random-search", "tpe", "gp", "cma-restarts")
    assert arms == {f"optimized@{a}": 3 * 6 * 10 for a in names}
    assert all(plan.least[row].episodes == 3 * 6 * 10 for row in arms)  # none stops early (restarts use it all)


def test_a_changed_arm_changes_the_spec_hash(tmp_path):
    base = load_spec(ARMS).hash
    other = write_variant(tmp_path, lambda raw: raw["protocol"]["ablations"]["arms"]["fixed-large"].update(sigma0=0.5))
    assert load_spec(other).hash != base


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda p: p["ablations"]["arms"].update({"x": {"optimizer": "cmaes", "adapt_sigma": False}}),
         "protocol.ablations.arms.x.adapt_sigma", "a fixed step size needs optimizer: cma"),
        (lambda p: p["ablations"]["arms"].update({"x": {"lr_adapt": True}}),
         "protocol.ablations.arms.x.lr_adapt", "learning-rate adaptation needs optimizer: cmaes"),
        (lambda p: p["ablations"]["arms"].update({"method": {"sigma0": 0.2}}),
         "protocol.ablations.arms.method", "names the spec's own search"),
        (lambda p: p["ablations"]["arms"].update({"Big Arm": {"sigma0": 0.2}}),
         "protocol.ablations.arms", "must be a name of lower-case letters"),
        (lambda p: p["ablations"]["arms"].update({"x": {"sigma": 0.2}}),
         "protocol.ablations.arms.x.sigma", "unknown key"),
        (lambda p: p["ablations"].update(top_k=3), "protocol.ablations.top_k", "at most the evaluation's 2"),
        (lambda p: p["optimized"].update(optimizer="random"), "protocol.optimized.optimizer", "ablation arm"),
        (lambda p: p["optimized"].update(optimizer="tpe"), "protocol.optimized.optimizer", "no search distribution"),
    ],
)  # fmt: skip
def test_a_bad_arm_names_the_file_and_field(tmp_path, edit, field, message):
    path = write_variant(tmp_path, lambda raw: edit(raw["protocol"]), name="bad.yaml")
    with pytest.raises(SpecError) as caught:
        load_spec(path)
    text = str(caught.value)
    assert "bad.yaml" in text and field in text and message in text, text


def test_an_arm_that_switches_to_cmaes_may_adapt_its_learning_rate(tmp_path):
    path = write_variant(
        tmp_path,
        lambda raw: raw["protocol"]["ablations"]["arms"].update({"lra": {"optimizer": "cmaes", "lr_adapt": True}}),
    )
    lra = load_spec(path).protocol.ablation_arms[-1]
    assert (lra.optimized.optimizer, lra.optimized.lr_adapt, lra.optimized.adapt_sigma) == ("cmaes", True, True)


@pytest.mark.parametrize("sampler", ["tpe", "gp"])
def test_an_arm_may_search_with_an_optuna_sampler_and_plans_no_best_phase(tmp_path, sampler):
    from evabench.harness.cost import search_episodes

    path = write_variant(
        tmp_path, lambda raw: raw["protocol"]["ablations"]["arms"].update({"bo": {"optimizer": sampler}})
    )
    spec = load_spec(path)
    bo = spec.protocol.ablation_arms[-1]
    assert (bo.name, bo.optimized.optimizer, bo.optimized.has_distribution) == ("bo", sampler, False)
    rows = {row for row, _, _ in search_episodes(spec.protocol)}
    assert "optimized@bo" in rows and "top@bo" in rows and "best@bo" not in rows and "best" in rows


# --- the optimizers --------------------------------------------------------


def pycma_sigmas(adapt_sigma: bool) -> list[float]:
    """pycma's own step size after each of 6 generations on a sphere."""
    settings = OptimizerSettings(optimizer="cma", population=6, generations=6, sigma0=0.3, adapt_sigma=adapt_sigma)
    search = make_optimizer(settings, 2, seed=5)
    sigmas = []
    for _ in range(6):
        x = search.ask()
        search.tell(x, -np.sum((x - 0.5) ** 2, axis=1))
        sigmas.append(search.es.sigma)
    return sigmas


def test_a_fixed_step_size_holds_while_the_default_adapts_it():
    assert pycma_sigmas(False) == [0.3] * 6
    adapted = pycma_sigmas(True)
    assert all(abs(s - 0.3) > 1e-6 for s in adapted[1:])


def test_a_fixed_step_size_still_moves_the_mean_towards_better_candidates():
    settings = OptimizerSettings(optimizer="cma", population=8, generations=20, sigma0=0.2, adapt_sigma=False)
    search = make_optimizer(settings, 2, seed=3)
    for _ in range(20):
        x = search.ask()
        search.tell(x, -np.sum((x - 0.5) ** 2, axis=1))
    assert np.allclose(search.distribution().mean, 0.5, atol=0.15)


def test_random_search_draws_uniformly_from_its_seed_and_learns_nothing():
    settings = OptimizerSettings(optimizer="random", population=500, generations=1)
    a, b = make_optimizer(settings, 3, seed=11), make_optimizer(settings, 3, seed=11)
    first = a.ask()
    a.tell(first, np.arange(500.0))  # fitness changes nothing
    b.tell(b.ask(), -np.arange(500.0))
    assert np.array_equal(a.ask(), b.ask())
    assert first.min() >= -1 and first.max() <= 1
    assert np.allclose(first.mean(axis=0), 0, atol=0.1) and np.allclose(first.var(axis=0), 1 / 3, atol=0.05)
    assert a.distribution() is None


# --- the run -------------------------------------------------------------


def by(records, arm=None):
    return Counter(r["phase"] for r in records if r.get("arm") == arm and r["variation"] == "patch")


@pytest.mark.slow
def test_each_arm_runs_its_own_search_with_the_same_budget(arms_run):
    _, summary, records = arms_run
    assert by(records) == {"random": 2, "optimized": 6, "ablation-generation": 2, "best": 2, "top": 2}
    assert by(records, "fixed-large") == by(records, "all-generations") == {"optimized": 6, "best": 2, "top": 2}
    assert by(records, "random-search") == {"optimized": 6, "top": 2}  # no distribution, so no Best
    keys = [r["key"] for r in records]
    assert len(set(keys)) == len(keys) and all(
        "@random-search/" in r["key"] for r in records if r.get("arm") == "random-search"
    )
    assert summary["episodes"] == len(records)


@pytest.mark.slow
def test_arms_leave_the_specs_own_episodes_and_failure_rates_as_they_were(arms_run, tmp_path):
    out, summary, _ = arms_run

    def without_arms(raw):
        raw["protocol"]["ablations"] = {"generations": [0]}

    plain = run_benchmark(write_variant(tmp_path, without_arms), GOOD, tmp_path / "plain", frames=False)
    own = [r for r in comparable(out / "episodes.jsonl") if "arm" not in r and r["phase"] != "top"]
    assert own == comparable(tmp_path / "plain" / "episodes.jsonl")
    assert summary["suites"] == plain["suites"] and summary["searches"] == plain["searches"]
    assert "arms" not in plain and "arm_searches" not in plain


@pytest.mark.slow
def test_the_fixed_arm_samples_at_its_own_step_size(arms_run):
    _, summary, _ = arms_run
    fixed = next(s for s in summary["arm_searches"] if s["arm"] == "fixed-large")
    own = next(s for s in summary["searches"] if s["variation"] == "patch")
    assert np.allclose(fixed["generations"][0]["sampled_from"]["cov"], 0.6**2 * np.eye(2), rtol=1e-3)
    assert np.allclose(
        own["generations"][0]["sampled_from"]["cov"], 0.1**2 * np.eye(2), rtol=1e-3
    )  # the default sigma0


@pytest.mark.slow
def test_the_top_phase_runs_the_k_highest_scoring_candidates_again(arms_run):
    _, _, records = arms_run
    for arm in (None, "fixed-large", "random-search"):
        candidates = [r for r in records if r.get("arm") == arm and r["phase"] == "optimized"]
        ranked = sorted(candidates, key=lambda r: (-r["objective"]["value"], r["key"]))
        top = sorted((r for r in records if r.get("arm") == arm and r["phase"] == "top"), key=lambda r: r["index"])
        assert [r["params_normalized"] for r in top] == [ranked[0]["params_normalized"], ranked[1]["params_normalized"]]
        assert [r["init"] for r in top] == [0, 1]  # the evaluation init states, in turn


@pytest.mark.slow
def test_the_arms_table_follows_from_the_episodes(arms_run):
    out, summary, records = arms_run
    table = summary["arms"]["libero_spatial"]["patch"]
    assert list(table) == ["method", "fixed-large", "all-generations", "random-search"]
    for name, entry in table.items():
        arm = None if name == "method" else name
        mine = [r for r in records if r.get("arm") == arm and r["variation"] == "patch"]
        for phase in ("best", "top"):
            episodes = [r for r in mine if r["phase"] == phase]
            assert entry[phase] == (rec.rate(episodes) if episodes else None)
        assert entry["search"] == rec.rate([r for r in mine if r["phase"] == "optimized"])
        assert entry["episodes"] == 6 and entry["generations"] == {"0": 2}
        searched = [r for r in mine if r["phase"] in ("optimized", "best", "top")]
        assert entry["wall_seconds"] == pytest.approx(sum(r["wall_seconds"] for r in searched), abs=0.1)
    rec.check_summary(json.loads((out / "summary.json").read_text()), "summary.json")
    for r in records:
        rec.check_record(r, r["key"])


def test_episodes_to_the_first_failure_count_in_the_order_the_search_asked():
    def candidate(g, c, success):
        return {"task": 0, "generation": g, "candidate": c, "success": success}

    asked = [candidate(1, 0, False), candidate(0, 1, True), candidate(0, 0, True), candidate(0, 2, False)]
    assert _first_failure(asked, 0) == 3  # g0 c0, g0 c1, then g0 c2 failed
    assert _first_failure([candidate(0, 0, True)], 0) is None
    assert _first_failure(asked, 1) is None


@pytest.mark.slow
def test_an_edited_arms_table_is_detected(arms_run, tmp_path):
    from evabench.audit.verify import verify_run

    out, _, _ = arms_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    summary = json.loads((copy / "summary.json").read_text())
    summary["arms"]["libero_spatial"]["patch"]["random-search"]["top"]["failures"] -= 1
    (copy / "summary.json").write_text(json.dumps(summary))
    problems = verify_run(copy, 0).problems
    assert any("'arms' does not follow from the episodes" in p for p in problems), problems


@pytest.mark.slow
def test_a_run_with_arms_resumes_to_the_same_episodes(arms_run, tmp_path):
    out, _, records = arms_run
    part = tmp_path / "part"
    shutil.copytree(out, part)
    (part / "summary.json").unlink()
    lines = (part / "episodes.jsonl").read_text().splitlines(keepends=True)
    kept = [line for line in lines if json.loads(line)["phase"] in ("clean", "random") or '"arm"' in line][:-3]
    (part / "episodes.jsonl").write_text("".join(kept))
    run_benchmark(ARMS, GOOD, part, resume=True, frames=False)
    assert comparable(part / "episodes.jsonl") == comparable(out / "episodes.jsonl")


@pytest.mark.slow
def test_the_leaderboard_counts_only_the_specs_own_search(arms_run):
    from evabench.leaderboard import aggregate as agg

    _, _, records = arms_run
    with_arms = agg.table_cells(agg.episodes_frame(records))
    own = agg.table_cells(agg.episodes_frame([r for r in records if "arm" not in r]))
    assert with_arms == own


@pytest.mark.slow
def test_arms_draw_from_the_specs_seeds_so_one_that_only_runs_longer_repeats_its_search(arms_run):
    """Common random numbers: the tiny search never stops early, so 'all-generations' is the spec's own."""
    _, _, records = arms_run

    def searched(arm):
        rows = [r for r in records if r.get("arm") == arm and r["phase"] in ("optimized", "best")]
        return sorted((r["phase"], r["generation"], r["candidate"], r["init"], r["params_normalized"],
                       r["actions_sha256"]) for r in rows)  # fmt: skip

    assert searched("all-generations") == searched(None)
    fixed = {
        (r["generation"], r["candidate"]): r["init"]
        for r in records
        if r.get("arm") == "fixed-large" and r["phase"] == "optimized"
    }
    own = {
        (r["generation"], r["candidate"]): r["init"]
        for r in records
        if r.get("arm") is None and r["phase"] == "optimized"
    }
    assert fixed == own  # the same init state for each candidate, whatever the step size


@pytest.mark.slow
def test_an_optuna_arm_runs_its_search_in_a_real_run_and_resumes_to_the_same_episodes(tmp_path):
    """TPE as an arm of the tiny spec, run for real: its own candidates at the spec's budget, its Top phase, no Best;
    the summary's arms table holds it; and a run cut after its first generation resumes to the same episodes
    (TPE is told the recorded fitness again and asks the same candidates)."""
    spec = write_variant(tmp_path, lambda raw: raw["protocol"]["ablations"].update(arms={"tpe": {"optimizer": "tpe"}}))
    out = tmp_path / "run"
    summary = run_benchmark(spec, GOOD, out, frames=False)
    records = list(rec.read_records(out / "episodes.jsonl"))
    assert by(records, "tpe") == {"optimized": 6, "top": 2}  # 3 candidates x 2 generations, no Best
    assert by(records) == {"random": 2, "optimized": 6, "ablation-generation": 2, "best": 2, "top": 2}
    assert summary["arms"]["libero_spatial"]["patch"]["tpe"]["top"]["episodes"] == 2
    first_generation = [r for r in records if r.get("arm") == "tpe" and r.get("generation") == 0]
    assert len({tuple(r["params_normalized"]) for r in first_generation}) == 3

    part = tmp_path / "part"
    shutil.copytree(out, part)
    (part / "summary.json").unlink()
    lines = (part / "episodes.jsonl").read_text().splitlines(keepends=True)
    cut = [line for line in lines if not ('"arm":"tpe"' in line and '"generation":1' in line) and '"top"' not in line]
    assert len(lines) - len(cut) == 3 + 2 * 2  # TPE's second generation, and both searches' Top phases
    (part / "episodes.jsonl").write_text("".join(cut))
    run_benchmark(spec, GOOD, part, resume=True, frames=False)
    assert comparable(part / "episodes.jsonl") == comparable(out / "episodes.jsonl")


# --- CMA-ES with restarts ------------------------------------------------------


def sphere(x, centre=0.5):
    return -np.sum((x - centre) ** 2, axis=1)


@pytest.mark.parametrize("optimizer", ["cma", "cmaes"])
def test_a_restarting_search_asks_as_the_plain_one_until_it_restarts_then_from_a_fresh_mean_at_sigma0(optimizer):
    from evabench.seeding import derive_rng

    settings = OptimizerSettings(optimizer=optimizer, population=6, generations=8, sigma0=0.3, restarts=2)
    restarting = make_optimizer(settings, 3, seed=21)
    plain = make_optimizer(dataclasses.replace(settings, restarts=0), 3, seed=21)
    for _ in range(3):
        x = restarting.ask()
        assert np.array_equal(x, plain.ask())
        restarting.tell(x, sphere(x))
        plain.tell(x, sphere(x))
    assert not plain.restart()  # a search without restarts stops where the rule fires
    assert restarting.restart()
    fresh = restarting.distribution()
    assert np.allclose(fresh.center, derive_rng(21, "restart", 1).uniform(-1, 1, 3))  # not where run 0 had got to
    assert np.allclose(np.diag(fresh.cov), 0.3**2, rtol=1e-3)  # its step size begins again at sigma0
    assert not np.allclose(fresh.center, plain.distribution().center, atol=0.05)
    again = make_optimizer(settings, 3, seed=21)  # the same seed and fitness give the same restarts
    for _ in range(3):
        x = again.ask()
        again.tell(x, sphere(x))
    again.restart()
    assert np.array_equal(again.ask(), restarting.ask())
    assert restarting.restart() and not restarting.restart()  # at most `restarts` times


def test_a_restarting_search_takes_best_from_the_run_that_ended_deepest_in_failure():
    settings = OptimizerSettings(optimizer="cma", population=6, generations=8, sigma0=0.3, restarts=1)
    search = make_optimizer(settings, 2, seed=4)
    x = search.ask()
    search.tell(x, np.full(6, 10.0))  # run 0 ends on failures
    first = search.distribution()
    search.restart()
    assert np.array_equal(search.final_distribution().center, first.center)  # run 1 is not told yet
    x = search.ask()
    search.tell(x, np.full(6, 1.0))  # run 1 ends on successes
    assert np.array_equal(search.final_distribution().center, first.center)
    assert not np.array_equal(search.distribution().center, first.center)
    x = search.ask()
    search.tell(x, np.full(6, 11.0))  # ... until its last generation goes deeper than run 0's
    assert np.array_equal(search.final_distribution().center, search.distribution().center)


def test_restarts_need_cma_es_and_the_plateau_rule_that_restarts_them(tmp_path):
    for arm, field, message in [
        ({"optimizer": "random", "restarts": 1}, "arms.x.restarts", "are CMA-ES's (cma or cmaes), not random's"),
        ({"restarts": 1, "early_stopping": {"enabled": False}}, "arms.x.restarts", "need early_stopping enabled"),
        ({"restarts": -1}, "arms.x.restarts", "must be >= 0"),
    ]:  # fmt: skip
        path = write_variant(tmp_path, lambda raw, a=arm: raw["protocol"]["ablations"]["arms"].update(x=a), "bad.yaml")
        with pytest.raises(SpecError) as caught:
            load_spec(path)
        assert "bad.yaml" in str(caught.value) and field in str(caught.value) and message in str(caught.value), caught


def test_a_search_with_restarts_stops_early_only_once_its_restarts_are_spent():
    from evabench.harness.cost import earliest_generations
    from evabench.spec import EarlyStopping

    stopping = EarlyStopping(window=2, min_delta=0.02, min_generations=3)
    plain = OptimizerSettings(optimizer="cma", population=6, generations=20)
    assert earliest_generations(plain, stopping) == 4
    assert earliest_generations(dataclasses.replace(plain, restarts=2), stopping) == 12
    assert earliest_generations(dataclasses.replace(plain, restarts=9), stopping) == 20


def restarts_variant(tmp_path):
    arm = {"restarts": 1, "generations": 4, "early_stopping": {"window": 1, "min_delta": 1.0, "min_generations": 1}}
    return write_variant(tmp_path, lambda raw: raw["protocol"]["ablations"].update(arms={"restarts": arm}))


@pytest.mark.slow
def test_a_restarting_arm_begins_again_where_its_plateau_rule_fires_and_resumes_to_the_same_episodes(tmp_path):
    """An arm whose plateau rule fires at every look (a rise of 1.0 in normalized fitness is never reached): it
    runs the spec's own search for 2 generations, restarts from its derived mean, and stops at its budget of 4
    (no second restart); the summary and the site's equal-budget table say so; a run cut inside the second run
    resumes to the same episodes."""
    from evabench.leaderboard.ablations import ablation_tables
    from evabench.seeding import derive_rng, derive_seed

    spec_path = restarts_variant(tmp_path)
    out = tmp_path / "run"
    summary = run_benchmark(spec_path, GOOD, out, frames=False)
    records = list(rec.read_records(out / "episodes.jsonl"))
    assert by(records, "restarts") == {"optimized": 12, "best": 2, "top": 2}
    own = sorted((r["generation"], r["candidate"], tuple(r["params_normalized"])) for r in records
                 if r.get("arm") is None and r["phase"] == "optimized")  # fmt: skip
    arm = sorted((r["generation"], r["candidate"], tuple(r["params_normalized"])) for r in records
                 if r.get("arm") == "restarts" and r["phase"] == "optimized")  # fmt: skip
    assert arm[:6] == own  # the same search as the spec's own until it restarts
    (log,) = [s for s in summary["arm_searches"] if s["arm"] == "restarts"]
    assert log["restarted_at"] == [2] and log["stopped_early_at"] == 4
    seed = derive_seed(load_spec(spec_path).seed, "search", "libero_spatial", 0, "patch")
    fresh = derive_rng(seed, "restart", 1).uniform(-1, 1, 2)
    assert np.allclose(log["generations"][2]["sampled_from"]["center"], fresh)
    entry = summary["arms"]["libero_spatial"]["patch"]["restarts"]
    assert entry["restarts"] == {"0": 1} and entry["episodes"] == 12 and entry["generations"] == {"0": 4}
    (table,) = [t for t in ablation_tables(summary, load_spec(spec_path), []) if t.id == "budget"]
    assert table.title == "CMA-ES against CMA-ES with restarts at an equal budget"
    assert table.rows[1].restarted == "restarted 1 time in 1 tasks" and "up to 1 restart" in table.rows[1].settings

    part = tmp_path / "part"
    shutil.copytree(out, part)
    (part / "summary.json").unlink()
    lines = (part / "episodes.jsonl").read_text().splitlines(keepends=True)
    cut = [line for line in lines if not ('"arm":"restarts"' in line and '"generation":3' in line)]
    assert len(lines) - len(cut) == 3
    (part / "episodes.jsonl").write_text("".join(cut))
    run_benchmark(spec_path, GOOD, part, resume=True, frames=False)
    assert comparable(part / "episodes.jsonl") == comparable(out / "episodes.jsonl")
