"""locate=ga: the paper's compass-error optimisation (eq. 21-28), float-encoded genetic algorithm.

The paper minimises J(E) with GALib; GALib has no maintained Python equivalent and J is cheap
and low-dimensional (N = 3..12 genes), so the GA is written here in vectorised numpy: one
population-wide evaluation of J per generation.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.errors import InputError
from sweeploc_cli.stagekit.compass_error import CompassErrorProblem
from sweeploc_cli.stagekit.locator import Locator

log = logging.getLogger(__name__)


def genetic_minimise(
    cost: Callable[[np.ndarray], np.ndarray],
    n_genes: int,
    bound: float,
    rng: np.random.Generator,
    population: int = 80,
    generations: int = 150,
    patience: int = 40,
    tournament: int = 3,
    crossover_rate: float = 0.9,
    blend: float = 0.5,
    mutation_scale: float = 0.15,
    elite: int = 2,
    init_spread: float | None = None,
    min_improvement: float = 1e-4,
) -> tuple[np.ndarray, float, int]:
    """Minimise cost over [-bound, bound]^n_genes; returns (best genes, best cost, generations).

    cost maps (P, n_genes) -> (P,). Tournament selection, blend (BLX-alpha) crossover, Gaussian
    mutation whose step shrinks over the generations, and elitism. The all-zero individual
    (the raw bearings) is always in the first population, so the result is never worse than
    no correction. Stops early after `patience` generations that improve the best cost by less
    than the fraction `min_improvement`.
    """
    if population < max(4, elite + 2) or generations < 1 or bound <= 0 or n_genes < 1:
        raise ValueError("genetic_minimise needs population >= 4, generations >= 1, bound > 0")
    spread = bound if init_spread is None else init_spread
    pop = np.clip(rng.normal(0.0, spread, (population, n_genes)), -bound, bound)
    pop[0] = 0.0
    fitness = cost(pop)
    n_children = population - elite
    mutation_rate = max(1.0 / n_genes, 0.2)
    best_cost, stale, generation = float(fitness.min()), 0, 0
    for generation in range(1, generations + 1):
        order = np.argsort(fitness, kind="stable")
        elites, elite_fitness = pop[order[:elite]], fitness[order[:elite]]
        mothers = pop[_tournament(fitness, n_children, tournament, rng)]
        fathers = pop[_tournament(fitness, n_children, tournament, rng)]
        # BLX-alpha: each gene uniform on the parents' interval widened by `blend` each side.
        low, high = np.minimum(mothers, fathers), np.maximum(mothers, fathers)
        span = high - low
        children = rng.uniform(low - blend * span, high + blend * span)
        keep_mother = rng.random(n_children) >= crossover_rate
        children[keep_mother] = mothers[keep_mother]
        step = mutation_scale * bound * (1.0 - 0.9 * generation / generations)
        mutate = rng.random(children.shape) < mutation_rate
        children += mutate * rng.normal(0.0, step, children.shape)
        children = np.clip(children, -bound, bound)
        pop = np.vstack([elites, children])
        fitness = np.concatenate([elite_fitness, cost(children)])
        current = float(fitness.min())
        if current < best_cost - min_improvement * max(abs(best_cost), 1e-9):
            best_cost, stale = current, 0
        else:
            stale += 1
            if stale >= patience:
                break
    best = int(np.argmin(fitness))
    return pop[best].copy(), float(fitness[best]), generation


def _tournament(fitness: np.ndarray, n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n winners, each the fittest of `size` individuals drawn at random."""
    entrants = rng.integers(0, len(fitness), (n, size))
    return entrants[np.arange(n), np.argmin(fitness[entrants], axis=1)]


class GeneticLocator(Locator):
    name = "ga"
    version = 2  # 2: states its regions and low_confidence
    description = "paper eq. 21-28: per-landmark compass errors by a genetic algorithm"
    settings = (
        Setting(
            "alpha_m2_per_deg2",
            0.01,
            "J adds m^2 (intersection disagreement) to alpha * deg^2 (corrections). A 1 deg error "
            "moves a bearing line by d * pi/180 m at landmark distance d; with d ~ 5.7 m, typical "
            "of the paper's venues (Fig. 11), that is 0.1 m, so alpha = 0.1^2 = 0.01 m^2/deg^2 "
            "charges a correction what the disagreement it could remove would cost: E only grows "
            "where it buys at least as much agreement.",
            range=">=0",
        ),
        Setting(
            "error_bound_deg",
            30.0,
            "|eps_i| limit: beyond this the landmark is wrong, not noisy",
            range=">0",
        ),
        Setting("population", 80, range="4..10000"),
        Setting("generations", 150, range="1..100000"),
        Setting(
            "patience", 40, "stop after this many generations without improvement", range=">=1"
        ),
        Setting("tournament", 3, range="1..100"),
        Setting("crossover_rate", 0.9, range="0..1"),
        Setting(
            "mutation_scale",
            0.15,
            "initial mutation std as a fraction of error_bound_deg",
            range=">=0",
        ),
        Setting("elite", 2, range=">=0"),
        Setting(
            "init_spread_deg",
            10.0,
            "first population ~ N(0, this): compass errors are small",
            range=">=0",
        ),
        Setting("seed", 0, range=">=0"),
        Setting("sigma_deg", 4.0, "per-bearing noise, for the reported CRB", range=">0"),
        Setting("bias_prior_deg", 10.0, "compass bias std, for the reported CRB", range=">0"),
    )

    def solve(self, site, build, sightings, prior) -> dict:
        conf = self.conf
        if int(conf["elite"]) > int(conf["population"]) - 2:
            raise InputError("locate.elite must be at most locate.population - 2")
        problem = CompassErrorProblem(site, build, sightings, float(conf["alpha_m2_per_deg2"]))
        errors, best_cost, generations = genetic_minimise(
            problem.cost,
            len(sightings),
            float(conf["error_bound_deg"]),
            np.random.default_rng(int(conf["seed"])),
            population=int(conf["population"]),
            generations=int(conf["generations"]),
            patience=int(conf["patience"]),
            tournament=int(conf["tournament"]),
            crossover_rate=float(conf["crossover_rate"]),
            mutation_scale=float(conf["mutation_scale"]),
            elite=int(conf["elite"]),
            init_spread=float(conf["init_spread_deg"]),
        )
        log.debug("locate=ga: J = %.4g after %d generations", best_cost, generations)
        return problem.result(
            self.name, errors, float(conf["sigma_deg"]), float(conf["bias_prior_deg"])
        )


@hookimpl
def sweeploc_register_stages(register):
    register(GeneticLocator)
