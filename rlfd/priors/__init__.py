"""Behavioural priors: what the residual corrects. Demonstrations (`demos`), the models fit to them
(Cartesian DMPs `dmp`, the SE(3) stable vector field `msvf` on the `se3` chart, behaviour cloning `bc`),
and `bases`, the one BasePolicy protocol every base policy implements."""
