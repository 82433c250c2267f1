"""CMA-ES in the normalized box [-1, 1]^d, through pycma ('cma') or cmaes ('cmaes'); random search ('random').

Both draw only from generators seeded by us: pycma through its `randn` option
(with `seed: nan`, so it neither seeds nor reads `np.random`), cmaes from its
own seeded RandomState. Fitness is maximized here and negated for both.
`distribution()` is the true sampling distribution: for pycma the covariance
includes its per-coordinate scalings, not only sigma^2 C.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


class PycmaSearch:
    def __init__(self, settings: OptimizerSettings, dim: int, seed: int):
        import cma

        rng = np.random.default_rng(seed)
        self.es = cma.CMAEvolutionStrategy(
            np.full(dim, settings.mu0),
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


class CmaesSearch:
    def __init__(self, settings: OptimizerSettings, dim: int, seed: int):
        import cmaes

        self.popsize = settings.population
        self.opt = cmaes.CMA(
            mean=np.full(dim, settings.mu0),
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


class RandomSearch:
    """Uniform samples of the box, a population per generation, learning nothing: the baseline CMA-ES must beat
    at an equal number of episodes. It has no search distribution, so no Best phase."""

    def __init__(self, settings: OptimizerSettings, dim: int, seed: int):
        self.popsize, self.dim = settings.population, dim
        self.rng = np.random.default_rng(seed)

    def ask(self) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(self.popsize, self.dim))

    def tell(self, x: np.ndarray, fitness: np.ndarray) -> None:
        pass

    def distribution(self) -> None:
        return None


SEARCHES = {"cma": PycmaSearch, "cmaes": CmaesSearch, "random": RandomSearch}


def make_optimizer(settings: OptimizerSettings, dim: int, seed: int) -> PycmaSearch | CmaesSearch | RandomSearch:
    return SEARCHES[settings.optimizer](settings, dim, seed)
