"""CMA-ES in the normalized box [-1, 1]^d, through pycma ('cma') or cmaes ('cmaes'), either with restarts;
random search ('random'); Optuna's TPE ('tpe') and Gaussian-process ('gp') samplers.

Both draw only from generators seeded by us: pycma through its `randn` option
(with `seed: nan`, so it neither seeds nor reads `np.random`), cmaes from its
own seeded RandomState. Fitness is maximized here and negated for both.
`distribution()` is the true sampling distribution: for pycma the covariance
includes its per-coordinate scalings, not only sigma^2 C.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evabench.seeding import derive_rng, derive_seed
from evabench.spec import OptimizerSettings


@dataclass(frozen=True)
class Distribution:
    """N(center, cov) in normalized coordinates, mapped into the box [-1, 1]^d.

    `mapping` says how a draw reaches the box: 'clip' (cmaes resamples, then
    clips), or 'fold' (pycma's BoundTransform, which folds coordinates back
    into the bounds). `mean` is the mapped centre, where the search points.
    """

    center: np.ndarray
    cov: np.ndarray
    mapping: str = "clip"

    def into_box(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        if self.mapping == "fold":
            import cma

            transform = cma.boundary_handler.BoundTransform([-1.0, 1.0])
            return np.array([transform.repair(v) for v in np.atleast_2d(z)]).reshape(z.shape)
        return np.clip(z, -1.0, 1.0)

    @property
    def mean(self) -> np.ndarray:
        return self.into_box(self.center)

    def sample(self, rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
        """n normalized vectors from N(center, scale^2 cov), mapped into the box."""
        z = rng.multivariate_normal(self.center, (scale**2) * self.cov, size=n, method="eigh")
        return self.into_box(z)

    def as_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "center": self.center.tolist(), "cov": self.cov.tolist(),
                "mapping": self.mapping}  # fmt: skip


class _Search:
    """What every search answers besides ask and tell."""

    def distribution(self) -> Distribution | None:
        """The distribution the next `ask` samples from (None: the search keeps none)."""
        return None

    def final_distribution(self) -> Distribution | None:
        """The distribution a Best phase samples from once the search has ended."""
        return self.distribution()

    def restart(self) -> bool:
        """Start again where the plateau rule fired; False: this search does not restart (or has no restart
        left), so it stops."""
        return False


class PycmaSearch(_Search):
    def __init__(self, settings: OptimizerSettings, dim: int, seed: int, mean: np.ndarray | None = None):
        import cma

        rng = np.random.default_rng(seed)
        self.es = cma.CMAEvolutionStrategy(
            np.full(dim, settings.mu0) if mean is None else np.asarray(mean, dtype=float),
            settings.sigma0,
            {
                "popsize": settings.population,
                "bounds": [-1.0, 1.0],
                "seed": np.nan,
                "randn": lambda *shape: rng.standard_normal(shape),
                "verbose": -9,
                "maxiter": settings.generations,
                "tolflatfitness": 10**9,
                "tolfun": 0,
                "tolx": 0,
                "tolfunhist": 0,
                "AdaptSigma": settings.adapt_sigma,  # True: pycma's default step-size adaptation
            },
        )

    def ask(self) -> np.ndarray:
        return np.array(self.es.ask())

    def tell(self, x: np.ndarray, fitness: np.ndarray) -> None:
        self.es.tell(list(x), list(-np.asarray(fitness, dtype=float)))

    def distribution(self) -> Distribution:
        es = self.es
        scale = np.ones(len(es.mean)) * es.sigma_vec.scaling * es.gp.scales
        cov = es.sigma**2 * (scale[:, None] * es.sm.C * scale[None, :])
        return Distribution(center=np.asarray(es.mean, dtype=float), cov=np.asarray(cov), mapping="fold")


class CmaesSearch(_Search):
    def __init__(self, settings: OptimizerSettings, dim: int, seed: int, mean: np.ndarray | None = None):
        import cmaes

        self.popsize = settings.population
        self.opt = cmaes.CMA(
            mean=np.full(dim, settings.mu0) if mean is None else np.asarray(mean, dtype=float),
            sigma=settings.sigma0,
            bounds=np.array([[-1.0, 1.0]] * dim),
            seed=seed % 2**32,
            population_size=settings.population,
            lr_adapt=settings.lr_adapt,
        )

    def ask(self) -> np.ndarray:
        return np.array([self.opt.ask() for _ in range(self.popsize)])

    def tell(self, x: np.ndarray, fitness: np.ndarray) -> None:
        self.opt.tell([(xi, -float(f)) for xi, f in zip(x, fitness, strict=True)])

    def distribution(self) -> Distribution:
        opt = self.opt
        return Distribution(center=np.array(opt._mean, dtype=float), cov=opt._sigma**2 * np.array(opt._C, dtype=float))


class RandomSearch(_Search):
    """Uniform samples of the box, a population per generation, learning nothing: the baseline CMA-ES must beat
    at an equal number of episodes. It has no search distribution, so no Best phase."""

    def __init__(self, settings: OptimizerSettings, dim: int, seed: int):
        self.popsize, self.dim = settings.population, dim
        self.rng = np.random.default_rng(seed)

    def ask(self) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(self.popsize, self.dim))

    def tell(self, x: np.ndarray, fitness: np.ndarray) -> None:
        pass


class OptunaSearch(_Search):
    """One of Optuna's samplers over the box, asked a population per generation and told its fitness (maximized).

    'tpe': the tree-structured Parzen estimator, multivariate (it models the coordinates jointly) and with the
    constant liar, so that the candidates of one generation, asked before any is told, differ. 'gp':
    Gaussian-process Bayesian optimization (it needs torch and scipy). Both draw their first generation at
    random (`n_startup_trials` = the population) and model the rest on what they were told. Seeded by us, they
    give the same candidates for the same seed and fitness. No search distribution, so no Best phase."""

    def __init__(self, settings: OptimizerSettings, dim: int, seed: int):
        import warnings

        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.popsize, self.dim = settings.population, dim
        with warnings.catch_warnings():  # multivariate TPE and the constant liar are marked experimental
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if settings.optimizer == "tpe":
                sampler = optuna.samplers.TPESampler(
                    seed=seed % 2**32, n_startup_trials=self.popsize, multivariate=True, constant_liar=True
                )
            else:
                sampler = optuna.samplers.GPSampler(seed=seed % 2**32, n_startup_trials=self.popsize)
        self.study = optuna.create_study(direction="maximize", sampler=sampler)
        self.space = {f"z{i}": optuna.distributions.FloatDistribution(-1.0, 1.0) for i in range(dim)}
        self.asked: list = []

    def ask(self) -> np.ndarray:
        import warnings

        import optuna

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            self.asked = [self.study.ask(self.space) for _ in range(self.popsize)]
        return self._candidates()

    def _candidates(self) -> np.ndarray:
        """The asked trials' parameters, one row each."""
        return np.array([[trial.params[f"z{i}"] for i in range(self.dim)] for trial in self.asked])

    def tell(self, x: np.ndarray, fitness: np.ndarray) -> None:
        """The fitness of the candidates the last `ask` gave, in its order: Optuna's trials carry their own
        parameters, so candidates other than those asked are refused rather than credited to the wrong trial."""
        asked = self._candidates()
        if np.shape(x) != asked.shape or not np.array_equal(np.asarray(x, dtype=float), asked):
            raise ValueError("tell() takes the candidates of the last ask(), in the order it gave them")
        for trial, value in zip(self.asked, fitness, strict=True):
            self.study.tell(trial, float(value))
        self.asked = []


class Restarting(_Search):
    """CMA-ES with restarts at the same population, so that it spends the same budget as the search it extends.

    Its first run is the plain search (the same seed, mean and step size), so until the plateau rule first fires
    it asks what that search asks. Each `restart` begins a fresh CMA-ES at sigma0 around a mean drawn uniformly
    in the box, both from generators derived from the search's seed and the restart's number. The Best phase
    samples from the run whose last generation's median fitness was the highest: the distribution that sat
    deepest in failure when it ended (the earliest such run where several tie)."""

    def __init__(self, settings: OptimizerSettings, dim: int, seed: int):
        self.settings, self.dim, self.seed = settings, dim, seed
        self.runs: list[PycmaSearch | CmaesSearch] = [SEARCHES[settings.optimizer](settings, dim, seed)]
        self.medians: list[float | None] = [None]
        """Each run's last generation's median fitness (None: not yet told)."""

    def ask(self) -> np.ndarray:
        return self.runs[-1].ask()

    def tell(self, x: np.ndarray, fitness: np.ndarray) -> None:
        self.runs[-1].tell(x, fitness)
        self.medians[-1] = float(np.median(fitness))

    def distribution(self) -> Distribution:
        return self.runs[-1].distribution()

    def final_distribution(self) -> Distribution:
        told = [i for i, median in enumerate(self.medians) if median is not None]
        if not told:
            return self.distribution()
        return self.runs[max(told, key=lambda i: (self.medians[i], -i))].distribution()

    def restart(self) -> bool:
        k = len(self.runs)
        if k > self.settings.restarts:
            return False
        mean = derive_rng(self.seed, "restart", k).uniform(-1.0, 1.0, self.dim)
        search = SEARCHES[self.settings.optimizer]
        self.runs.append(search(self.settings, self.dim, derive_seed(self.seed, "restart", k), mean=mean))
        self.medians.append(None)
        return True


SEARCHES = {"cma": PycmaSearch, "cmaes": CmaesSearch, "random": RandomSearch, "tpe": OptunaSearch, "gp": OptunaSearch}


def make_optimizer(settings: OptimizerSettings, dim: int, seed: int) -> _Search:
    if settings.restarts:
        return Restarting(settings, dim, seed)
    return SEARCHES[settings.optimizer](settings, dim, seed)
