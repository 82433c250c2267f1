import numpy as np
import pytest

from evabench.search import PlateauStopper, make_optimizer, objective
from evabench.search.objective import cosines
from evabench.spec import OptimizerSettings


def test_identical_actions_score_minus_their_count():
    a = np.random.default_rng(0).uniform(-1, 1, (10, 7))
    terms = objective(a, a, failed=False, failure_weight=21, max_steps=10)
    assert terms.cosine_sum == pytest.approx(10) and terms.value == pytest.approx(-10)
    assert terms.aligned_steps == 10


def test_opposite_actions_and_failure():
    a = np.ones((4, 7))
    terms = objective(a, -a, failed=True, failure_weight=21, max_steps=10)
    assert terms.value == pytest.approx(4 + 21)
    assert terms.normalized == pytest.approx(25 / 31)


def test_alignment_truncates_to_the_shorter_episode():
    clean = np.tile([1, 0, 0, 0, 0, 0, 0], (8, 1)).astype(float)
    adv = np.tile([0, 1, 0, 0, 0, 0, 0], (3, 1)).astype(float)
    terms = objective(clean, adv, failed=False, failure_weight=17, max_steps=8)
    assert terms.aligned_steps == 3 and terms.cosine_sum == pytest.approx(0)


def test_zero_actions():
    z, one = np.zeros((1, 7)), np.ones((1, 7))
    assert cosines(z, z)[0] == 1.0 and cosines(z, one)[0] == 0.0


def test_any_failure_outweighs_any_success():
    n = 20
    best_success = objective(np.ones((n, 7)), -np.ones((n, 7)), False, 2 * n + 1, n).value
    worst_failure = objective(np.ones((n, 7)), np.ones((n, 7)), True, 2 * n + 1, n).value
    assert worst_failure > best_success


def test_plateau_stops_on_a_flat_median_and_not_while_improving():
    stopper = PlateauStopper(window=3, min_delta=0.05, min_generations=4)
    assert not any(stopper.update(np.array([0.1 * g])) for g in range(12))  # rising 0.3 per window
    flat = PlateauStopper(window=3, min_delta=0.05, min_generations=4)
    stops = [flat.update(np.array([0.5, 0.5 + 0.001 * g])) for g in range(10)]
    assert stops.index(True) == 5  # generation 6: 2 windows seen, no rise
    off = PlateauStopper(window=3, min_delta=0.05, min_generations=4, enabled=False)
    assert not any(off.update(np.array([0.0])) for _ in range(20))


@pytest.mark.parametrize("name", ["cma", "cmaes"])
def test_candidates_are_reproducible_whatever_touches_np_random(name):
    settings = OptimizerSettings(optimizer=name, population=5, generations=10, sigma0=0.2, lr_adapt=name == "cmaes")

    def run(noise_seed):
        np.random.seed(noise_seed)
        opt = make_optimizer(settings, 3, seed=99)
        out = []
        for _ in range(6):
            np.random.random(7)  # someone else draws from the global generator
            x = opt.ask()
            out.append(x)
            opt.tell(x, -np.sum((x - 0.4) ** 2, axis=1))
        return np.array(out), opt.distribution()

    (a, da), (b, db) = run(1), run(2)
    assert np.array_equal(a, b)
    assert np.array_equal(da.mean, db.mean) and np.array_equal(da.cov, db.cov)
    assert not np.array_equal(a, run_other_seed(settings))
    assert (np.abs(a) <= 1).all()


def run_other_seed(settings):
    opt = make_optimizer(settings, 3, seed=100)
    return np.array([opt.ask() for _ in range(6)])


@pytest.mark.parametrize("name", ["cma", "cmaes"])
def test_logged_distribution_is_the_sampling_distribution(name):
    """Candidates' spread matches the reported covariance (pycma: including its scalings)."""
    settings = OptimizerSettings(optimizer=name, population=400, generations=5, sigma0=0.05)
    opt = make_optimizer(settings, 2, seed=3)
    x = opt.ask()
    opt.tell(x, -np.sum((x - 0.2) ** 2, axis=1))
    dist = opt.distribution()
    x = opt.ask()
    assert dist.mean.shape == (2,) and dist.cov.shape == (2, 2)
    assert np.allclose(x.mean(axis=0), dist.mean, atol=4 * np.sqrt(dist.cov.diagonal().max() / 400))
    assert np.allclose(np.cov(x.T), dist.cov, rtol=0.25, atol=1e-6)


@pytest.mark.parametrize("name", ["cma", "cmaes"])
def test_search_finds_a_small_failure_region(name):
    """A synthetic problem shaped like ours: success everywhere but a small corner of the box."""
    settings = OptimizerSettings(optimizer=name, population=10, generations=30, sigma0=0.3, lr_adapt=name == "cmaes")
    opt = make_optimizer(settings, 3, seed=0)
    target = np.array([0.6, -0.5, 0.4])
    best = -np.inf
    for _ in range(30):
        x = opt.ask()
        dist = np.linalg.norm(x - target, axis=1)
        fitness = -dist + 10.0 * (dist < 0.15)
        best = max(best, fitness.max())
        opt.tell(x, fitness)
    assert best > 9
    assert opt.distribution().mean.shape == (3,)
    assert np.linalg.norm(opt.distribution().mean - target) < 0.15


@pytest.mark.parametrize("name", ["tpe", "gp"])
def test_optuna_samplers_give_the_same_candidates_for_the_same_seed_and_learn_from_what_they_are_told(name):
    """Optuna's samplers as ablation arms: seeded by us (nothing drawn from np.random changes them), inside the
    box, a first generation at random and the rest pulled towards what scored well; no Best distribution."""
    settings = OptimizerSettings(optimizer=name, population=5, generations=8)
    target = np.array([0.6, -0.5, 0.4])

    def run(seed, noise_seed):
        np.random.seed(noise_seed)
        opt = make_optimizer(settings, 3, seed=seed)
        out = []
        for _ in range(8):
            np.random.random(7)  # someone else draws from the global generator
            x = opt.ask()
            out.append(x)
            opt.tell(x, -np.linalg.norm(x - target, axis=1))
        assert opt.distribution() is None
        return np.array(out)

    a, b = run(7, 1), run(7, 2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, run(8, 1))
    opt = make_optimizer(settings, 3, seed=7)
    x = opt.ask()
    for other in (x[::-1], x[:3], x + 1e-9):  # told other candidates than asked: refused, not misattributed
        with pytest.raises(ValueError, match="candidates of the last ask"):
            opt.tell(other, np.zeros(len(other)))
    opt.tell(x, np.zeros(5))
    assert a.shape == (8, 5, 3) and (np.abs(a) <= 1).all()
    assert len({tuple(x) for x in a[-1]}) == 5  # one generation's candidates differ, though asked before any is told
    # after the random first generation, they come far closer than uniform samples do at the same budget
    nearest = np.linalg.norm(a - target, axis=2).min(axis=1)
    uniform = make_optimizer(OptimizerSettings(optimizer="random", population=5, generations=8), 3, seed=7)
    nearest_uniform = min(np.linalg.norm(uniform.ask() - target, axis=1).min() for _ in range(7))
    assert nearest[1:].min() < 0.25 * nearest[0] and nearest[1:].min() < 0.5 * nearest_uniform


def test_the_equal_budget_table_names_the_searches_it_holds():
    from evabench.leaderboard.ablations import TABLES, budget_wording

    committed = next((t, n) for tid, t, n in TABLES if tid == "budget")
    assert budget_wording(["random"]) == committed  # the committed ablation result's page keeps its bytes
    title, note = budget_wording(["random", "tpe"])
    assert title == "CMA-ES against random search and Optuna's TPE sampler at an equal budget"
    assert "random search and Optuna's TPE sampler against CMA-ES" in note
