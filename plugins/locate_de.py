"""locate=de: the paper's objective J(E) (eq. 28) minimised by scipy's differential evolution.

Same problem as locate=ga (eq. 27 weights, accessible-floor penalty), a different optimiser:
scipy.optimize.differential_evolution, seeded, with the whole population evaluated at once.
"""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.stagekit.compass_error import CompassErrorProblem
from sweeploc_cli.stagekit.locator import Locator

log = logging.getLogger(__name__)


class DifferentialEvolutionLocator(Locator):
    name = "de"
    version = 2  # 2: states its regions and low_confidence
    description = "paper eq. 28 minimised by scipy differential evolution"
    settings = (
        Setting(
            "alpha_m2_per_deg2",
            0.01,
            "as locate=ga: a 1 deg error ~ 0.1 m of line shift at 5.7 m",
            range=">=0",
        ),
        Setting("error_bound_deg", 30.0, range=">0"),
        Setting(
            "popsize",
            6,
            "scipy's multiplier: population = popsize * number of landmarks",
            range="1..1000",
        ),
        Setting("maxiter", 60, range="1..100000"),
        Setting(
            "init_spread_deg",
            10.0,
            "initial population ~ N(0, this): compass errors are small",
            range=">=0",
        ),
        Setting("tol", 1e-3, range=">0"),
        Setting(
            "atol_m2",
            1e-4,
            "J is ~0 for consistent bearings, so a relative tol alone never stops",
            range=">=0",
        ),
        Setting("polish", False, "L-BFGS-B on this piecewise objective: 3-5x the time, no gain"),
        Setting("seed", 0, range=">=0"),
        Setting("sigma_deg", 4.0, "per-bearing noise, for the reported CRB", range=">0"),
        Setting("bias_prior_deg", 10.0, "compass bias std, for the reported CRB", range=">0"),
    )

    def solve(self, site, build, sightings, prior) -> dict:
        from scipy.optimize import differential_evolution

        conf = self.conf
        problem = CompassErrorProblem(site, build, sightings, float(conf["alpha_m2_per_deg2"]))
        bound = float(conf["error_bound_deg"])
        if bound <= 0:
            raise ValueError(f"error_bound_deg must be positive, got {bound}")

        rng = np.random.default_rng(int(conf["seed"]))
        members = max(5, int(conf["popsize"]) * len(sightings))
        spread = float(conf["init_spread_deg"])

        def cost(x: np.ndarray):
            # Vectorised calls pass (N, S); the polishing minimiser passes one vector (N,).
            x = np.asarray(x, float)
            return problem.cost(x[None, :])[0] if x.ndim == 1 else problem.cost(x.T)

        solution = differential_evolution(
            cost,
            [(-bound, bound)] * len(sightings),
            popsize=int(conf["popsize"]),
            maxiter=int(conf["maxiter"]),
            tol=float(conf["tol"]),
            atol=float(conf["atol_m2"]),
            polish=bool(conf["polish"]),
            rng=rng,
            init=_initial_population(len(sightings), members, spread, bound, rng),
            vectorized=True,
            updating="deferred",
        )
        log.debug("locate=de: J = %.4g after %d evaluations", solution.fun, solution.nfev)
        return problem.result(
            self.name, solution.x, float(conf["sigma_deg"]), float(conf["bias_prior_deg"])
        )


def _initial_population(n_genes, members, spread, bound, rng) -> np.ndarray:
    """Errors drawn around zero (the raw bearings are the first member), within the bounds."""
    population = np.clip(rng.normal(0.0, spread, (members, n_genes)), -bound, bound)
    population[0] = 0.0
    return population


@hookimpl
def sweeploc_register_stages(register):
    register(DifferentialEvolutionLocator)
