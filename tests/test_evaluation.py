"""Evaluation rollouts: the batched rollout of many episodes gives each episode's own rollout, and under a
vmap over seeds its scan starts with every carry leaf batched (one batching pass of the physics' body)."""

import jax
import jax.numpy as jnp
import numpy as np
from point_reach import PointReach

from rlfd import evaluation


def _act(obs):
    return jnp.tanh(obs[..., 2:] * 3.0)  # toward the goal: some episodes succeed, at different steps


def test_batched_rollouts_give_each_episodes_own_rollout():
    env = PointReach()
    keys = jax.random.split(jax.random.PRNGKey(0), 5)
    final, (reward, metrics, done) = evaluation.rollouts(env, _act, keys, 12, keep=lambda s: s.done)
    one = jax.vmap(lambda k: evaluation.rollout(env, _act, k, 12, keep=lambda s: s.done))
    final_each, (reward_each, metrics_each, done_each) = one(keys)
    assert reward.shape == (5, 12) and metrics["success"].shape == (5, 12)
    np.testing.assert_allclose(reward, reward_each, rtol=1e-6)
    np.testing.assert_array_equal(metrics["success"], metrics_each["success"])
    np.testing.assert_allclose(final.data["pos"], final_each.data["pos"], rtol=1e-6)
    successes = np.asarray(metrics["success"]).max(axis=1)
    assert 0 < successes.sum() < 5 or np.unique(np.argmax(np.asarray(metrics["success"]), axis=1)).size > 1
    # The means evaluate reports are those of the episodes one at a time.
    batched = evaluation.evaluate(env, _act, keys, 12)
    each = jax.vmap(lambda k: evaluation.episode_result(env, _act, k, 12))(keys)
    for name, value in batched.items():
        np.testing.assert_allclose(value, np.mean(each[name]), rtol=1e-6, err_msg=name)


def _scan_batching_passes(monkeypatch, fn, *args) -> int:
    """How many times tracing `fn` batches a scan's body (JAX's scan batching rule calls batch_jaxpr once
    per round until the carry's batching settles)."""
    from jax._src.interpreters import batching

    calls = []
    original = batching.batch_jaxpr

    def counted(*a, **k):
        calls.append(1)
        return original(*a, **k)

    with monkeypatch.context() as m:
        m.setattr(batching, "batch_jaxpr", counted)
        jax.make_jaxpr(fn)(*args)
    return len(calls)


def test_depend_on_batches_a_scans_carry_from_the_start_under_vmap(monkeypatch):
    """A carry leaf that does not depend on the vmapped input (here a running sum) enters a vmapped scan
    unbatched, so the scan's batching rule batches the body a second time once it finds the leaf batched
    after a step (for peg's evaluation, a pass over the whole physics step each time). `depend_on` ties
    every leaf to the input: one pass, and the values are unchanged."""

    def run(key, tie):
        carry = {"x": jax.random.normal(key, (3,)), "total": jnp.zeros(())}
        if tie:
            carry = evaluation.depend_on(carry, key)

        def body(c, _):
            return {"x": c["x"] * 0.5, "total": c["total"] + c["x"].sum()}, c["total"]

        return jax.lax.scan(body, carry, None, length=4)

    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    untied = _scan_batching_passes(monkeypatch, jax.vmap(lambda k: run(k, False)), keys)
    tied = _scan_batching_passes(monkeypatch, jax.vmap(lambda k: run(k, True)), keys)
    assert untied == 2 and tied == 1, (untied, tied)
    np.testing.assert_array_equal(jax.vmap(lambda k: run(k, True))(keys)[1], jax.vmap(lambda k: run(k, False))(keys)[1])


def test_force_metrics_report_their_episode_peak_up_to_its_end():
    """peak_<force> is the largest value of the steps up to the episode's first done, beside its mean;
    other metrics get no peak."""
    force = jnp.array([1.0, 4.0, 2.0, 9.0])  # the 9 N comes after the episode ended
    metrics = {"success": jnp.zeros(4), "contact_force": force, "commanded_torque": force / 2, "distance": force}
    out, alive = evaluation._summary(jnp.zeros(4), metrics, jnp.array([0.0, 0.0, 1.0, 0.0]), 4)
    np.testing.assert_array_equal(alive, [1, 1, 1, 0])
    assert out["peak_contact_force"] == 4.0 and out["peak_commanded_torque"] == 2.0
    np.testing.assert_allclose(out["mean_contact_force"], 7.0 / 3)
    assert "peak_distance" not in out and "peak_success" not in out
