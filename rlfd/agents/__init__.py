"""Learners: each builds its networks and losses from Brax's parts and exposes init / train_updates /
evaluate as pure functions of a train state, so `rlfd.training` compiles and runs any of them alike."""
