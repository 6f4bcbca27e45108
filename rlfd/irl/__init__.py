"""Learned costs by model-based inverse RL (MBIRL, docs/methods.md §13): cost representations over keypoint
trajectories (`costs`), the bi-level optimisation that learns them through a differentiable rollout
(`bilevel`) and a learned keypoint dynamics model that can stand in for MJX (`dynamics`)."""
