"""A synthetic DMP prior for the insertion tests: a straight minimum-jerk descent from 9 cm above the seat in
2.2 s (the DMP's shape; an episode gives it its own start and goal), fit without an expert demonstration
to compile."""

import numpy as np

from envs.base import min_jerk
from rlfd.priors import bases


def straight_descent_prior(dt: float) -> bases.DMPPrior:
    times = np.linspace(0.0, 2.2, 45)
    s = np.asarray(min_jerk(times / times[-1]))
    positions = np.stack([np.zeros_like(s), np.zeros_like(s), 0.095 - 0.09 * s], axis=1)
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (len(times), 1))
    return bases.DMPPrior(bases.fit_dmp({"times": times, "positions": positions, "quaternions": quaternions}), dt)
