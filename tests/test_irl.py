"""MBIRL's pieces (rlfd/irl): gradients of a keypoint loss through an MJX rollout against central finite
differences, with and without contact; the bi-level (outer) gradient against finite differences; and a
learned cost that ranks the demonstration below perturbed trajectories. The demonstration is the placing
expert's episode from the demonstration's start in tests/placing_helpers.py's batch."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from placing_helpers import NAME, ROWS, batch, env

import envs
from envs.placing import RADIUS
from rlfd.irl import bilevel, costs, dynamics

pytestmark = pytest.mark.xdist_group(NAME)  # the placing batch: one worker compiles it

T_GRAD = 6  # steps of the rollout whose gradient is checked
EPS = 1e-3  # the central differences' step in action units
OUTER_FD = {"inner_lr": 100.0, "eps": 0.05, "tolerance": 0.02}  # the outer gradient's check through MJX


def _demo():
    b = batch()
    row = ROWS["starts"][0]
    return jnp.asarray(b["keypoints"][row]), jnp.asarray(b["action"][row]), jnp.asarray(b["first"].data.qpos[row])


@pytest.fixture(scope="module")
def rollout_gradients():
    """AD and central-difference gradients of L(u) = Σ_t Σ_k ‖z_{t,k}(u) − z_goal,k‖² over T_GRAD steps of
    the MJX rollout, at two points: from the demonstration's start in free space (no contact: the capsule
    stays over 8 cm above the table) and from the capsule pressed 1 mm into the table and dragged along it
    (in contact on most steps). One compiled program: value_and_grad over all the perturbed rows."""
    e = env()
    rng = np.random.default_rng(0)
    free_u = 0.3 * rng.standard_normal((T_GRAD, 4))
    contact_u = np.array([[0.5, 0.3, -0.3, 0.4]] * T_GRAD) + 0.1 * rng.standard_normal((T_GRAD, 4))
    starts = [e.start(0), e.reset_to(jnp.array([0.0, 0.0, RADIUS - 0.001, 0.2]))]
    goal = e.goal_keypoints()

    def loss(u, case):
        s0 = jax.tree.map(lambda a, b: jnp.where(case == 0, a, b), *starts)

        def body(s, a):
            n = e.step(s, a)
            return n, (e.keypoints(n), n.data.qpos)

        _, (z, pose) = jax.lax.scan(body, s0, u)
        return jnp.sum(jnp.square(z - goal)), pose

    n = T_GRAD * 4
    basis = np.eye(n).reshape(n, T_GRAD, 4) * EPS
    rows_u, rows_case = [], []
    for case, u in enumerate((free_u, contact_u)):
        rows_u += [u[None], u + basis, u - basis]
        rows_case += [case] * (1 + 2 * n)
    u = jnp.asarray(np.concatenate(rows_u), jnp.float32)
    f = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))
    (values, poses), grads = jax.device_get(f(u, jnp.asarray(rows_case)))
    out = {}
    for case, name in enumerate(("free", "contact")):
        i = case * (1 + 2 * n)
        fd = (values[i + 1 : i + 1 + n] - values[i + 1 + n : i + 1 + 2 * n]) / (2 * EPS)
        out[name] = {"ad": grads[i].ravel(), "fd": fd, "pose": poses[i]}
    return out


def _relative_error(g):
    return np.linalg.norm(g["ad"] - g["fd"]) / np.linalg.norm(g["ad"])


def _component_errors(g):
    """|g_AD − g_FD| per component, relative to |g_AD| (floored at 1e-3 of its largest component)."""
    return np.abs(g["ad"] - g["fd"]) / (np.abs(g["ad"]) + 1e-3 * np.abs(g["ad"]).max())


# The MJX gradient program compiles in about a minute on two cores (65 s measured, load average 2-3): slow.
@pytest.mark.slow
def test_the_rollout_gradient_matches_finite_differences_in_free_space(rollout_gradients):
    """Measured (2-core CPU, float32, the tests' XLA flags): ‖g_AD − g_FD‖ / ‖g_AD‖ = 7e-4 at ε = 1e-3 (the
    finite differences' own float32 rounding; 7e-4 at ε = 3e-3 too, unvmapped, default flags)."""
    g = rollout_gradients["free"]
    assert g["pose"][:, 2].min() > RADIUS + 0.05  # no contact anywhere on this stretch
    assert _relative_error(g) < 1e-2


@pytest.mark.slow
def test_the_rollout_gradient_through_contact_matches_finite_differences_but_at_jumps(rollout_gradients):
    """Through the table contact the loss is only piecewise smooth: with one Newton iteration and a 4-step
    line search it jumps where the line search's outcome changes (seen: a jump of 3e-4 on a loss of 0.23
    within ±0.01 along a random direction of u, the slope on either side matching AD's). A jump inside ±ε
    of one coordinate spoils that finite difference alone, and where the jumps fall moves with rounding (the
    same point, unvmapped with the default XLA flags, gave a full relative error of 1e-3). Measured here:
    full relative error 2.1, from 4 of the 24 components (off by 3x); the median component error 2.5e-3,
    20 of 24 within 5%. So this asserts the median and the share, and that the stretch is in contact."""
    g = rollout_gradients["contact"]
    assert (g["pose"][:, 2] < RADIUS).sum() >= 3  # pressed into the table on half the steps or more
    errors = _component_errors(g)
    assert np.all(np.isfinite(g["ad"])) and np.median(errors) < 0.02 and (errors < 0.05).mean() >= 2 / 3, errors


def test_the_outer_gradient_matches_finite_differences():
    """dL/dψ through the unrolled inner loop (3 SGD steps) against central differences, on a tiny problem:
    an RBF cost of 3 basis functions, 5 steps of the task's commanded-motion model, float64."""
    z_demo, _, pose0 = _demo()
    e = env()
    horizon = 5
    config = bilevel.BilevelConfig(inner_steps=3, inner_lr=0.3)
    with jax.enable_x64(True):
        z_demo = jnp.asarray(z_demo[:horizon], jnp.float64)
        pose0 = jnp.asarray(pose0, jnp.float64)
        cost = costs.RBFCost.init(horizon, 3, num_basis=3)
        cost = cost.replace(log_weights=0.3 * jax.random.normal(jax.random.PRNGKey(1), cost.log_weights.shape))
        rollout = lambda a: e.commanded_keypoints(pose0, a)
        u0 = 0.05 * jax.random.normal(jax.random.PRNGKey(2), (horizon, 4))

        def loss(theta):
            return bilevel.outer_loss(cost.replace(log_weights=theta), rollout, z_demo[-1], z_demo, u0, config)

        theta = cost.log_weights
        grad = jax.jit(jax.grad(loss))(theta)
        eps = 1e-5
        basis = jnp.eye(theta.size).reshape(theta.size, *theta.shape) * eps
        batched = jax.jit(jax.vmap(loss))
        fd = (batched(theta + basis) - batched(theta - basis)) / (2 * eps)
        grad, fd = np.asarray(grad).ravel(), np.asarray(fd)
    assert np.linalg.norm(grad) > 1e-6 and np.abs(fd).max() > 1e-6  # not a trivial zero
    assert np.linalg.norm(grad - fd) / np.linalg.norm(grad) < 1e-6


# Its second-order MJX program compiles for minutes on two cores (971 s wall at load average 7): slow.
@pytest.mark.slow
def test_the_outer_gradient_through_mjx_is_finite_and_matches_finite_differences():
    """dL/dW through MJX itself, the inner loop's 2 SGD steps unrolled (the second, through the first's
    rollout, is where MJX's step is differentiated twice), against central differences along 3 random
    directions of W, on 2 control steps of one physics step each from the demonstration's start (the
    capsule clear of the table, where MJX's constraint solver has a zero search direction: without
    Placing._physics_step's free-space step this gradient is NaN). One compiled program: value_and_grad
    vmapped over W and its perturbations. float32. Measured (2-core CPU): max |g_AD − g_FD| / max |g_AD| =
    5.4e-4 along the 3 directions, ‖dL/dW‖ = 4.3e-6."""
    e = envs.make(NAME, horizon=2, n_substeps=1)
    start = e.start(0)
    config = bilevel.BilevelConfig(inner_steps=2, inner_lr=OUTER_FD["inner_lr"])
    z_demo = jnp.broadcast_to(e.keypoints(start), (2, 3, 3)) + jnp.array([0.004, -0.003, -0.002])
    u0 = 0.05 * jax.random.normal(jax.random.PRNGKey(0), (2, 4))
    rollout = bilevel.mjx_rollout(e, start)
    loss = lambda w: bilevel.outer_loss(costs.QuadraticCost(w), rollout, e.goal_keypoints(), z_demo, u0, config)
    w = jnp.ones((2, 3, 3))
    directions = jax.random.normal(jax.random.PRNGKey(1), (3, *w.shape))
    directions = directions / jnp.linalg.norm(directions.reshape(3, -1), axis=1)[:, None, None, None]
    eps = OUTER_FD["eps"]
    rows = jnp.concatenate([w[None], w + eps * directions, w - eps * directions])
    values, grads = jax.device_get(jax.jit(jax.vmap(jax.value_and_grad(loss)))(rows))
    assert np.all(np.isfinite(values)) and np.all(np.isfinite(grads)), grads
    ad = np.einsum("dtkx,tkx->d", np.asarray(directions), grads[0])
    fd = (values[1:4] - values[4:7]) / (2 * eps)
    assert np.abs(ad).max() > 1e-7  # not a trivial zero
    assert np.abs(ad - fd).max() < OUTER_FD["tolerance"] * np.abs(ad).max(), (ad, fd)


@pytest.fixture(scope="module")
def learned():
    """The time-dependent and RBF costs learnt on the demonstration (its 30 steps) by the bi-level loop
    through the commanded-motion model (fast to compile), one seed; with the default cost."""
    z_demo, _, pose0 = _demo()
    e = env()
    config = bilevel.BilevelConfig(inner_steps=10, inner_lr=0.05, outer_steps=60, outer_lr=0.1)
    rollout = lambda a: e.commanded_keypoints(pose0, a)
    u0 = bilevel.initial_actions(jax.random.PRNGKey(0), e.horizon, 4, config)
    out = {"default": costs.DefaultCost()}
    for name in ("time_dependent", "rbf"):
        cost0 = costs.make_cost(name, e.horizon, 3)
        cost, losses = jax.jit(lambda c: bilevel.learn_cost(c, rollout, z_demo[-1], z_demo, u0, config))(cost0)
        out[name] = (cost, np.asarray(losses))
    return out, z_demo


def _perturbed(z_demo: jax.Array) -> dict[str, jax.Array]:
    """The demonstration delayed and hurried by 3 steps, and lifted mid-way by a smooth 2 cm bump."""
    t = jnp.arange(z_demo.shape[0])
    bump = 0.02 * jnp.exp(-jnp.square((t - 12) / 4.0))[:, None, None] * jnp.array([0.0, 0.0, 1.0])
    return {
        "delayed": z_demo[jnp.maximum(t - 3, 0)],
        "hurried": z_demo[jnp.minimum(t + 3, len(t) - 1)],
        "lifted": z_demo + bump,
    }


def test_a_learned_cost_ranks_the_demonstration_below_perturbed_trajectories(learned):
    """The learned costs rank the demonstration below the delayed and the lifted trajectories. Not
    below the hurried one: with positive weights on distances to a fixed goal, a trajectory that is nearer
    the goal at every step costs less under any of the four costs, so each ranks the demonstration hurried
    (the same path 3 steps earlier) below it; what ranks it is that it reaches the goal sooner than the
    demonstration could, which only the dynamics rule out. Their inner loop does reproduce the demonstration
    far better than the default cost's. (A 2 cm sideways bump, across the capsule's way, was ranked below the
    demonstration by the time-dependent cost, by 0.03%: weights learnt on one demonstration need not rank
    every move off it.)"""
    out, z_demo = learned
    goal = z_demo[-1]
    for name in ("time_dependent", "rbf"):
        cost, losses = out[name]
        assert losses[-1] < 0.2 * losses[0], (name, losses[0], losses[-1])  # the outer loop learnt
        demo = float(cost(z_demo, goal))
        perturbed = {how: float(cost(z, goal)) for how, z in _perturbed(z_demo).items()}
        for how in ("delayed", "lifted"):
            assert demo < perturbed[how], (name, how, demo, perturbed)
        assert perturbed["hurried"] < demo  # the structural exception above
    # Reproduction through the same model: the learned costs' actions land far nearer the demonstration.
    e = env()
    pose0 = _demo()[2]
    config = bilevel.BilevelConfig(inner_steps=10, inner_lr=0.05)
    rollout = lambda a: e.commanded_keypoints(pose0, a)
    u0 = bilevel.initial_actions(jax.random.PRNGKey(0), e.horizon, 4, config)
    loss = {
        n: float(bilevel.outer_loss(c if n == "default" else c[0], rollout, goal, z_demo, u0, config))
        for n, c in out.items()
    }
    assert loss["time_dependent"] < 0.2 * loss["default"] and loss["rbf"] < 0.2 * loss["default"], loss


def test_the_keypoint_model_predicts_held_out_transitions():
    """The learned keypoint model, fit to the batch's other episodes (random and expert ones, 390
    transitions), predicts the demonstration's one-step keypoint motion far better than standing still,
    and its rollout is what the inner loop takes (actions [T, A] -> keypoints [T, K, 3])."""
    b = batch()
    demo_row = ROWS["starts"][0]
    first = b["first"].data.qpos
    e = env()
    z0 = np.stack([np.asarray(e.keypoints_of(jnp.asarray(q))) for q in first])
    z_all = np.concatenate([z0[:, None], b["keypoints"]], axis=1)  # [rows, T + 1, K, 3]
    train = [r for r in range(len(b["keys"])) if r not in (demo_row, ROWS["fault"], ROWS["repeat"])]
    data = {
        "z": jnp.asarray(z_all[train, :-1].reshape(-1, 3, 3)),
        "action": jnp.asarray(b["action"][train].reshape(-1, 4)),
        "z_next": jnp.asarray(z_all[train, 1:].reshape(-1, 3, 3)),
    }
    model, losses = jax.jit(lambda key, d: dynamics.fit(key, d, steps=600, batch_size=128))(jax.random.PRNGKey(0), data)
    assert losses[-20:].mean() < 0.2 * losses[:20].mean()
    z_prev, z_next = z_all[demo_row, :-1], z_all[demo_row, 1:]
    predicted = np.asarray(jax.vmap(model.step)(jnp.asarray(z_prev), jnp.asarray(b["action"][demo_row])))
    error = np.linalg.norm(predicted - z_next, axis=-1).mean()
    still = np.linalg.norm(z_prev - z_next, axis=-1).mean()
    assert error < 0.3 * still, (error, still)
    z = model.rollout(jnp.asarray(z0[demo_row]))(jnp.asarray(b["action"][demo_row]))
    assert z.shape == (e.horizon, 3, 3)


def test_train_py_irl_learns_a_cost_reproduces_and_writes_its_outputs(tmp_path, capsys):
    """`train.py irl` end to end, tiny: an RBF cost learnt through the commanded-motion model (2 seeds,
    5 outer steps, 10-step episodes), reproduced from both starts and executed in MJX; results.json holds
    each start's final distances per seed with their mean and std, the cost's parameters and weights per
    seed (which placing's learned-cost reward reads) and an outer loss that fell; the plot and the video are
    written."""
    import imageio.v3 as iio

    from rlfd import cli

    out = tmp_path / "irl"
    video = out / "reproduction.mp4"
    argv = ["irl", "--model", "commanded", "--cost", "rbf", "--seeds", "2", "--outer-steps", "5"]
    argv += ["--inner-steps", "3", "--env-config", "horizon=10", "--out", str(out), "--video", str(video)]
    assert cli.main([*argv, "--width", "96", "--height", "72"]) == 0
    assert "rbf cost through commanded" in capsys.readouterr().out
    r = json.loads((out / "results.json").read_text())
    assert (r["cost"], r["model"], r["horizon"]) == ("rbf", "commanded", 10)
    for start in ("start0", "start1"):
        final = r["results"][start]["final_distance_cm"]
        assert len(final) == 2 and all(np.isfinite(final))
        assert r["results"][start]["final_distance_cm_mean"] == pytest.approx(np.mean(final))
        assert r["results"][start]["final_distance_cm_std"] == pytest.approx(np.std(final))
    assert r["parameters_finite"] and np.shape(r["parameters"]["log_weights"]) == (2, 5, 3, 3)
    # Its weights W_ψ per seed are what placing's learned-cost reward reads (cost_from: the run directory).
    assert np.shape(r["weights"]) == (2, 10, 3, 3)
    learned = envs.make("placing", horizon=10, reward="learned_cost", cost_from=str(out), cost_seed=1)
    rbf = costs.RBFCost(jnp.asarray(r["parameters"]["log_weights"][1]))
    np.testing.assert_allclose(np.asarray(learned._cost_weights), np.asarray(costs.weights_of(rbf, 10, 3)), rtol=1e-5)
    assert np.all(np.asarray(r["outer_loss"]["last"]) < np.asarray(r["outer_loss"]["first"]))
    assert (out / "trajectories.png").stat().st_size > 1000
    hold = round(0.5 / 0.04)
    assert iio.imread(video).shape == (2 * (10 + 1 + hold), 72, 96, 3) == (r["video"]["frames"], 72, 96, 3)
